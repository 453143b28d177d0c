"""Training configuration: :class:`TrainConfig` (everything a run depends on) and the size
presets (`preset_config`)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from dcgrasp_ros.core.diffusion.model import DenoiserConfig
from dcgrasp_ros.core.diffusion.schedule import ScheduleConfig

__all__ = ['TrainConfig', 'MODEL_PRESETS', 'TRAIN_PRESETS', 'preset_config']


def _check_int(config, name: str, lo: int) -> None:
    v = getattr(config, name)
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ValueError(f'TrainConfig.{name}={v!r}: expected an int >= {lo}')


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on. `model.profile_size` / `rest_vertex_ids` are filled
    in from the corpus and the hand model when left at 0 / None."""

    model: DenoiserConfig = DenoiserConfig()
    schedule: ScheduleConfig = ScheduleConfig()
    steps: int = 6000
    batch_size: int = 256              # global batch (split over DDP ranks)
    lr: float = 1e-3
    warmup_steps: int = 200
    min_lr_ratio: float = 0.05         # cosine decays to lr * min_lr_ratio
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    ema_decay: float = 0.999
    lambda_dp: float = 1.0
    lambda_trans: float = 1.0
    lambda_rot: float = 1.0
    p_drop_shape: float = 0.1          # condition dropout (overrides the model config)
    p_drop_pose: float = 0.1
    seed: int = 0
    val_fraction: float = 0.1          # fraction of OBJECT ids held out for validation
    val_max_samples: int = 2048
    checkpoint_every: int = 500
    log_every: int = 50
    val_every: int = 0                 # 0: every checkpoint_every
    device: str = 'auto'               # auto (CUDA when present, else CPU) | cpu | cuda
    num_threads: int = 0               # torch CPU threads per process (0: auto, see train())
    time_budget_s: float = 0.0         # > 0: stop after this much training wall time; the cosine lr
                                       # schedule then follows max(step / steps, time / budget)
    hand_model: str = 'builtin'        # load_hand_model source (rest vertices from shape)
    view_share: float = 0.0            # share of samples read through one of their object's
                                       # single-view codes (corpus v2 views; issue 13)
    min_vcon_pct: float = 0.0          # > 0: train only on grasps whose V-Con (corpus quality
                                       # 'vcon_pct', percent of hand vertices within 1 cm) is at
                                       # least this (issue 14: contact-rich grasps); validation
                                       # keeps every grasp of its held-out objects
    table_codes: bool = False          # encode the corpus objects that stand on a support plane
                                       # (corpus v3 object_plane) with a patch of it in their BPS
                                       # (geometry.plane.table_patch); their single views are left
                                       # out (unless scene_views); the checkpoint records it (bps 'table_patch_m') and
                                       # the pipeline then encodes a request's plane the same way
    scene_views: str = ''              # a scene-views directory (training.scene_views): the single
                                       # views as the pipeline preprocesses them replace the
                                       # corpus' raw ones; with table_codes, table objects' views
                                       # carry the patch and the checkpoint records it
    init_from: str = ''                # a checkpoint directory: start from its EMA weights and keep its
                                       # normalisation (a warm start; same model config, hand and BPS)

    def __post_init__(self):
        for n in ('steps', 'batch_size', 'checkpoint_every', 'log_every', 'val_max_samples'):
            _check_int(self, n, 1)
        for n in ('warmup_steps', 'val_every', 'num_threads', 'seed'):
            _check_int(self, n, 0)
        if not self.lr > 0:
            raise ValueError(f'TrainConfig.lr={self.lr}: expected > 0')
        if not self.time_budget_s >= 0:
            raise ValueError(f'TrainConfig.time_budget_s={self.time_budget_s}: expected >= 0 seconds')
        for n in ('min_lr_ratio', 'ema_decay'):
            if not 0.0 <= getattr(self, n) <= 1.0:
                raise ValueError(f'TrainConfig.{n}={getattr(self, n)}: expected in [0, 1]')
        if not 0.0 <= self.min_vcon_pct < 100.0:
            raise ValueError(f'TrainConfig.min_vcon_pct={self.min_vcon_pct}: expected in [0, 100) percent')
        if not 0.0 <= self.view_share <= 1.0:
            raise ValueError(f'TrainConfig.view_share={self.view_share}: expected in [0, 1]')
        for n in ('p_drop_shape', 'p_drop_pose', 'val_fraction'):
            if not 0.0 <= getattr(self, n) < 1.0:
                raise ValueError(f'TrainConfig.{n}={getattr(self, n)}: expected in [0, 1)')
        for n in ('weight_decay', 'grad_clip', 'lambda_dp', 'lambda_trans', 'lambda_rot'):
            if not getattr(self, n) >= 0:
                raise ValueError(f'TrainConfig.{n}={getattr(self, n)}: expected >= 0')
        if self.device not in ('auto', 'cpu', 'cuda') and not str(self.device).startswith('cuda:'):
            raise ValueError(f"TrainConfig.device={self.device!r}: expected 'auto', 'cpu' or 'cuda[:i]'")

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d['model'] = self.model.to_dict()
        d['schedule'] = asdict(self.schedule)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> 'TrainConfig':
        d = dict(d)
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f'train config: unknown fields {unknown}')
        if 'model' in d:
            d['model'] = DenoiserConfig.from_dict(d['model'])
        if 'schedule' in d:
            d['schedule'] = ScheduleConfig(**d['schedule'])
        return cls(**d)


# Model sizes per preset; `tiny` is for tests. Measured on the 2-core CPU (see MODEL_CARD.md).
MODEL_PRESETS: dict[str, dict[str, Any]] = {
    'tiny': dict(width=32, depth=1, heads=2, bps_hidden=32, shape_hidden=32, num_rest_vertices=16),
    'small': dict(width=64, depth=3, heads=4, mlp_ratio=2.0, bps_hidden=128, shape_hidden=128,
                  num_rest_vertices=64),
    'default': dict(width=96, depth=3, heads=4, mlp_ratio=2.0, bps_hidden=256, shape_hidden=128,
                    num_rest_vertices=64),
    'large': dict(width=256, depth=8, heads=8, mlp_ratio=4.0, bps_hidden=512, shape_hidden=512,
                  num_rest_vertices=256),
}
TRAIN_PRESETS: dict[str, dict[str, Any]] = {
    'tiny': dict(steps=200, batch_size=16, lr=2e-3, warmup_steps=10, checkpoint_every=100, log_every=10,
                 ema_decay=0.9, num_threads=1),
    # small / default: sized for the shared 2-core CPU; the time budget bounds the wall time whatever
    # the machine's load (the cosine schedule follows the budget when it binds first)
    'small': dict(steps=8000, batch_size=256, lr=2e-3, warmup_steps=200, ema_decay=0.998,
                  time_budget_s=1200.0),
    'default': dict(steps=8000, batch_size=256, lr=1.5e-3, warmup_steps=200, ema_decay=0.998,
                    time_budget_s=2280.0),
    'large': dict(steps=100_000, batch_size=1024, lr=4e-4, warmup_steps=2000, ema_decay=0.9999,
                  checkpoint_every=2000, log_every=100),
}


def preset_config(name: str = 'default', *, baseline: bool = False, **overrides) -> TrainConfig:
    """A TrainConfig preset ('tiny', 'small', 'default', 'large'); keyword overrides replace
    TrainConfig fields; `baseline=True` trains the paper's Baseline (no Distance Profile)."""
    if name not in MODEL_PRESETS:
        raise ValueError(f'config preset {name!r}: expected one of {sorted(MODEL_PRESETS)}')
    model_over = overrides.pop('model', {})
    model = DenoiserConfig(**{**MODEL_PRESETS[name], 'predict_profile': not baseline, **model_over})
    return TrainConfig(model=model, **{**TRAIN_PRESETS[name], **overrides})
