"""Training of the Conditional Diffusion Transformer (paper Sec. 3.2).

    L = lambda_dp |D^ - D|^2 + lambda_trans |gamma^ - gamma|^2 + lambda_rot |theta^_6d - theta_6d|^2

with x0-prediction on per-dimension normalised targets (each term is the mean over its
dimensions), uniform DDPM timesteps, and random condition dropout (C_shape, C_pose) for the
multi-condition classifier-free guidance.

`train(config, corpus_dir, out_dir)` writes into `out_dir`:
    log.jsonl            one JSON object per logged step / validation
    train_config.json    the TrainConfig used
    training_state.pt    resume state: raw + EMA weights, optimizer, step, RNG, normalisation
    last/                checkpoint of the EMA weights at the latest checkpoint step
    final/               checkpoint of the EMA weights after the last step (what ships)

Randomness: every step draws its timesteps, noise and dropout masks from a torch.Generator
seeded with (seed, rank, step), and the data order from (seed, epoch), so resuming from any
checkpoint continues the exact same run. Weight initialisation uses `torch.random.fork_rng`
seeded by `seed` (the caller's global RNG state is left untouched).

Distributed: under `torchrun` (WORLD_SIZE > 1 in the environment) the model is wrapped in
torch DistributedDataParallel (env:// rendezvous, gloo on CPU, nccl on CUDA); each rank reads its
DistributedSampler-style shard of every epoch's permutation, rank 0 logs, validates and saves.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace
import json
import math
import os
from pathlib import Path
import time

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core.diffusion.checkpoint import load_checkpoint, read_checkpoint_config, save_checkpoint
from dcgrasp_ros.core.diffusion.model import Denoiser, DenoiserConfig, count_parameters
from dcgrasp_ros.core.diffusion.schedule import NoiseSchedule
from dcgrasp_ros.core.training.arrays import (Normalization, ShardedBatches, TrainingArrays, corpus_value,
                                              compute_normalization, corpus_bps_basis, corpus_bps_params,
                                              gather_batch, prepare_arrays, split_by_object, view_choice,
                                              with_table_codes)
from dcgrasp_ros.core.geometry.plane import table_patch_params
from dcgrasp_ros.core.training.config import TrainConfig

__all__ = ['STATE_FILE', 'LOG_FILE', 'TrainResult', 'Trainer', 'train', 'diffusion_loss', 'validation_loss',
           'lr_at']

STATE_FILE = 'training_state.pt'
LOG_FILE = 'log.jsonl'


# --------------------------------------------------------------------------------------------
# Loss and schedule
# --------------------------------------------------------------------------------------------
def diffusion_loss(pred: Tensor, x0: Tensor, cfg: DenoiserConfig, *, lambda_dp: float, lambda_trans: float,
                   lambda_rot: float) -> tuple[Tensor, dict[str, Tensor]]:
    """Eq. 4 on normalised targets; each term the mean squared error over its dimensions."""
    sq = (pred - x0) ** 2                                                  # (B, X)
    sl = cfg.slices
    parts = {'loss_trans': sq[:, sl['translation']].mean(), 'loss_rot': sq[:, sl['rot6d']].mean()}
    total = lambda_trans * parts['loss_trans'] + lambda_rot * parts['loss_rot']
    if cfg.predict_profile:
        parts['loss_dp'] = sq[:, sl['distance_profile']].mean()
        total = total + lambda_dp * parts['loss_dp']
    return total, parts


def _config_loss(pred: Tensor, x0: Tensor, model_cfg: DenoiserConfig, config: TrainConfig):
    return diffusion_loss(pred, x0, model_cfg, lambda_dp=config.lambda_dp, lambda_trans=config.lambda_trans,
                          lambda_rot=config.lambda_rot)


@torch.no_grad()
def validation_loss(model: Denoiser, schedule: NoiseSchedule, arrays: TrainingArrays, idx: Tensor,
                    norm: Normalization, config: TrainConfig, device, *, views: bool = False,
                    prefix: str = 'val_') -> dict[str, float]:
    """Loss of the full-condition model at evenly spaced timesteps and fixed noise; ``views``:
    every sample read through one of its object's single views (fixed choice)."""
    if len(idx) == 0:
        return {}
    was_training = model.training
    model.eval()
    g = torch.Generator().manual_seed(config.seed + 12345)
    idx = idx[torch.randperm(len(idx), generator=g)[: config.val_max_samples]]
    T = schedule.num_train_timesteps
    sums: dict[str, float] = {}
    n = 0
    for start in range(0, len(idx), 512):
        b = idx[start:start + 512].to(device)
        rows = view_choice(arrays, b, 1.0, torch.Generator().manual_seed(config.seed + start)) if views else None
        x0, bps, rest, d, r = gather_batch(arrays, b, norm, rows)
        t = (torch.arange(start, start + len(b)) * 7919 % T).to(device)
        noise = torch.randn(x0.shape, generator=g).to(device)
        pred = model(schedule.q_sample(x0, t, noise), t, bps, rest, d, r)
        total, parts = _config_loss(pred, x0, model.config, config)
        for k, v in {prefix + 'loss': total, **{prefix + k: v for k, v in parts.items()}}.items():
            sums[k] = sums.get(k, 0.0) + float(v) * len(b)
        n += len(b)
    model.train(was_training)
    return {k: v / n for k, v in sums.items()}


def lr_at(step: int, cfg: TrainConfig, time_fraction: float = 0.0) -> float:
    """Linear warm-up, then cosine decay to lr * min_lr_ratio over max(step, time) progress."""
    if cfg.warmup_steps and step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    p = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    p = max(p, time_fraction)
    p = min(max(p, 0.0), 1.0)
    return cfg.lr * (cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * p)))


def _param_groups(model: Denoiser, weight_decay: float):
    decay, no_decay = [], []
    for n, p in model.named_parameters():
        (decay if p.dim() >= 2 and not n.startswith(('token_embed', 'cond_embed', 'null_')) else no_decay).append(p)
    return [{'params': decay, 'weight_decay': weight_decay}, {'params': no_decay, 'weight_decay': 0.0}]


def _step_generator(seed: int, rank: int, step: int, device) -> torch.Generator:
    g = torch.Generator(device=device)
    g.manual_seed((seed * 1_000_003 + rank * 7_919 + step * 104_729) % (2 ** 63))
    return g


def _atomic_torch_save(obj, path: Path):
    tmp = path.with_name(path.name + '.tmp')
    torch.save(obj, tmp)
    os.replace(tmp, path)


# --------------------------------------------------------------------------------------------
# The trainer
# --------------------------------------------------------------------------------------------
@dataclass
class TrainResult:
    out_dir: str
    checkpoint: str               # out_dir/final
    steps: int
    train_loss: float             # mean of the last log window
    val: dict = field(default_factory=dict)
    wall_s: float = 0.0
    steps_per_s: float = 0.0
    world_size: int = 1
    num_parameters: int = 0


class Trainer:
    """One training run of one rank: data, model, EMA copy, optimiser and the run's bookkeeping.

    `run()` trains from the resume state (or step 0) to `config.steps` or the time budget;
    `train_step` is one optimiser step, `ema_update` the EMA weights after it."""

    def __init__(self, config: TrainConfig, corpus, out_dir: Path, *, resume: bool, progress: bool,
                 rank: int, world: int, device: torch.device):
        self.config, self.out_dir, self.progress = config, out_dir, progress
        self.rank, self.world, self.device, self.is_main = rank, world, device, rank == 0
        if config.batch_size % world:
            raise ValueError(f'TrainConfig.batch_size={config.batch_size}: must be divisible by the '
                             f'world size {world}')
        if self.is_main:
            out_dir.mkdir(parents=True, exist_ok=True)
        self.corpus = _load_corpus(corpus)
        self.bps_params = corpus_bps_params(self.corpus)
        if config.table_codes:
            patch = table_patch_params()
            self.corpus, n_table = with_table_codes(self.corpus, patch)
            if not n_table:
                raise ValueError('TrainConfig.table_codes: the corpus has no object on a support '
                                 'plane (object_plane; build corpus v3, `dcgrasp corpus --preset v3`)')
            self.bps_params['table_patch'] = patch
        if config.scene_views:
            from dcgrasp_ros.core.training.scene_views import with_scene_views
            patch = self.bps_params.get('table_patch')
            self.corpus = with_scene_views(self.corpus, config.scene_views, patch)
            if patch:
                self.bps_params['table_patch'] = dict(patch, views=True)
        model_cfg = replace(config.model, p_drop_shape=config.p_drop_shape, p_drop_pose=config.p_drop_pose)
        init_meta = read_checkpoint_config(config.init_from) if config.init_from else None
        if init_meta is not None:      # a warm start keeps the checkpoint's rest-vertex subset
            ids = init_meta['model'].get('rest_vertex_ids')
            model_cfg = replace(model_cfg, rest_vertex_ids=None if ids is None else tuple(ids))
        arrays, self.model_cfg = prepare_arrays(self.corpus, model_cfg, hand_model=config.hand_model,
                                                cache_dir=out_dir / 'cache' if self.is_main else None)
        self.train_idx, self.val_idx = split_by_object(arrays.object_id, config.val_fraction, config.seed)
        if config.min_vcon_pct > 0:
            self.train_idx = contact_rich(self.corpus, self.train_idx, config.min_vcon_pct)
        state = self._load_state(resume)
        init_weights = None
        if state is not None:
            norm = Normalization(state['target_mean'], state['target_std'], state['cond_stats'])
            self.warm_start = state.get('warm_start')
        elif init_meta is not None:
            init_weights, norm, self.warm_start = _warm_start(config.init_from, init_meta, self.model_cfg,
                                                              arrays.hand_model_id, self.corpus)
        else:
            norm, self.warm_start = compute_normalization(arrays, self.train_idx), None
        self._build_model(norm, state, init_weights)
        self.arrays = arrays.to(device)
        self.norm = norm.to(device)
        self.schedule = NoiseSchedule(config.schedule)
        self.per_rank = config.batch_size // world
        self.batches = ShardedBatches(self.train_idx, self.per_rank, rank, world, config.seed)
        self.val_every = config.val_every or config.checkpoint_every
        self.budget = float(config.time_budget_s)
        self.window: dict[str, float] = {}
        self.window_n = 0
        self.last_train_loss = float('nan')
        self.val: dict[str, float] = {}
        self.stopped_by_time = False
        self.log = self.bar = None

    # -- set-up ------------------------------------------------------------------------------
    def _load_state(self, resume: bool) -> dict | None:
        """The resume state in out_dir (None when absent or not resuming); same model config."""
        state_path = self.out_dir / STATE_FILE
        if not (resume and state_path.is_file()):
            return None
        state = torch.load(state_path, map_location='cpu', weights_only=False)
        saved_cfg = DenoiserConfig.from_dict(state['model_config'])
        if saved_cfg != self.model_cfg:
            raise ValueError(f'resume: the model config in {state_path} differs from this run\'s; use another '
                             f'--out or resume=False (saved {saved_cfg}, now {self.model_cfg})')
        return state

    def _build_model(self, norm: Normalization, state: dict | None, init_weights: dict | None = None) -> None:
        """Model (seeded init, or ``init_weights`` of a warm start), EMA copy, AdamW; restored
        from ``state`` when resuming; DDP wrap."""
        config = self.config
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            model = Denoiser(self.model_cfg)
        if init_weights is not None:
            model.load_state_dict(init_weights, strict=True)
        model.set_condition_stats(**norm.cond)
        model.to(self.device).train()
        self.model = model
        self.ema = copy.deepcopy(model).eval().requires_grad_(False)
        self.opt = torch.optim.AdamW(_param_groups(model, config.weight_decay), lr=config.lr,
                                     betas=(0.9, 0.99), foreach=True)
        self.start_step, self.prior_elapsed = 0, 0.0
        if state is not None:
            model.load_state_dict(state['model'])
            self.ema.load_state_dict(state['ema'])
            self.opt.load_state_dict(state['optimizer'])
            self.start_step = int(state['step'])
            torch.set_rng_state(state['torch_rng_state'])
            self.prior_elapsed = float(state.get('elapsed_s', 0.0))
        self.params, self.ema_params = list(model.parameters()), list(self.ema.parameters())
        self.buffers, self.ema_buffers = list(model.buffers()), list(self.ema.buffers())
        self.n_params = count_parameters(model)
        self.ddp = model
        if self.world > 1:
            from torch.nn.parallel import DistributedDataParallel
            self.ddp = DistributedDataParallel(model, device_ids=[self.device.index]
                                               if self.device.type == 'cuda' else None)

    def _open_outputs(self) -> None:
        """train_config.json, the log (start event on a fresh run), the progress bar; starts the clock."""
        if self.is_main:
            (self.out_dir / 'train_config.json').write_text(json.dumps(self.config.to_dict(), indent=1) + '\n')
            self.log = open(self.out_dir / LOG_FILE, 'a')
            if self.start_step == 0:
                self._log({'event': 'start', 'num_parameters': self.n_params, 'world_size': self.world,
                           'device': str(self.device), 'num_train': len(self.train_idx),
                           'num_val': len(self.val_idx), 'model': self.model_cfg.to_dict()})
            if self.progress:
                from tqdm import tqdm
                self.bar = tqdm(total=self.config.steps, initial=self.start_step, desc='train', unit='step',
                                dynamic_ncols=True)
        self.t0 = self.t_window = time.perf_counter()

    def _log(self, rec: dict) -> None:
        if self.log is not None:
            self.log.write(json.dumps(rec) + '\n')
            self.log.flush()

    def elapsed(self) -> float:
        """Training wall time over all sessions of this run; rank 0's value on every rank."""
        e = self.prior_elapsed + time.perf_counter() - self.t0
        if self.world > 1 and self.budget > 0:
            import torch.distributed as dist
            v = torch.tensor([e], dtype=torch.float64, device=self.device)
            dist.broadcast(v, src=0)
            e = float(v)
        return e

    # -- one step ----------------------------------------------------------------------------
    def train_step(self, step: int) -> tuple[float, Tensor | None]:
        """One optimiser step on this rank's batch of ``step``; returns (lr, grad norm or None)."""
        config, device, n = self.config, self.device, self.per_rank
        time_fraction = min(1.0, self.elapsed() / self.budget) if self.budget > 0 else 0.0
        lr = lr_at(step, config, time_fraction)
        for group in self.opt.param_groups:
            group['lr'] = lr
        g = _step_generator(config.seed, self.rank, step, device)
        idx = self.batches(step).to(device)
        rows = view_choice(self.arrays, idx, config.view_share,
                           _step_generator(config.seed + 7, self.rank, step, 'cpu'))
        x0, bps, rest, d, r = gather_batch(self.arrays, idx, self.norm, rows)
        t = self.schedule.sample_timesteps(n, generator=g, device=device)
        noise = torch.randn(x0.shape, generator=g, device=device)
        drop_shape, drop_pose = self.model.sample_drop_masks(n, generator=g, device=device)
        pred = self.ddp(self.schedule.q_sample(x0, t, noise), t, bps, rest, d, r,
                        force_drop_shape=drop_shape, force_drop_pose=drop_pose)
        loss, parts = _config_loss(pred, x0, self.model_cfg, config)
        if not torch.isfinite(loss):
            raise FloatingPointError(f'training loss is {float(loss)} at step {step}; lower TrainConfig.lr')
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        gnorm = (torch.nn.utils.clip_grad_norm_(self.params, config.grad_clip, foreach=True)
                 if config.grad_clip else None)
        self.opt.step()
        self.ema_update(step)
        for k, v in {'loss': loss, **parts}.items():
            self.window[k] = self.window.get(k, 0.0) + float(v.detach())
        self.window_n += 1
        return lr, gnorm

    @torch.no_grad()
    def ema_update(self, step: int) -> None:
        """EMA weights <- lerp towards the raw weights (decay warmed up as (1+s)/(10+s)); buffers copied."""
        decay = min(self.config.ema_decay, (1 + step) / (10 + step))
        torch._foreach_lerp_(self.ema_params, self.params, 1.0 - decay)
        for be, bm in zip(self.ema_buffers, self.buffers):
            be.copy_(bm)

    def _log_window(self, done: int, lr: float, gnorm: Tensor | None) -> None:
        """Mean losses of the steps since the last log line (all-reduced over ranks)."""
        keys = sorted(self.window)
        vals = torch.tensor([self.window[k] / self.window_n for k in keys], dtype=torch.float64)
        if self.world > 1:
            import torch.distributed as dist
            vals = vals.to(self.device)
            dist.all_reduce(vals)
            vals = vals.cpu() / self.world
        rec = dict(zip(keys, vals.tolist()))
        self.last_train_loss = rec['loss']
        now = time.perf_counter()
        self._log({'step': done, **rec, 'lr': lr, 'grad_norm': float(gnorm) if gnorm is not None else None,
                   'steps_per_s': self.window_n / max(now - self.t_window, 1e-9), 'time_s': now - self.t0})
        if self.bar is not None:
            self.bar.set_postfix(loss=f'{rec["loss"]:.4f}', lr=f'{lr:.2e}')
        self.window, self.window_n, self.t_window = {}, 0, now

    def evaluate(self) -> dict[str, float]:
        """Validation loss of the EMA model on the held-out objects (full clouds; and through
        their single views as ``val_view_*`` when the corpus has views)."""
        out = validation_loss(self.ema, self.schedule, self.arrays, self.val_idx, self.norm, self.config,
                              self.device)
        if self.arrays.num_views:
            out.update(validation_loss(self.ema, self.schedule, self.arrays, self.val_idx, self.norm,
                                       self.config, self.device, views=True, prefix='val_view_'))
        return out

    def _after_step(self, done: int, lr: float, gnorm: Tensor | None) -> None:
        """Time budget, logging, validation and the periodic checkpoint after step ``done``."""
        config = self.config
        if self.budget > 0 and done < config.steps and self.elapsed() >= self.budget:
            self.stopped_by_time = True
        last = done == config.steps or self.stopped_by_time
        if done % config.log_every == 0 or last:
            self._log_window(done, lr, gnorm)
        if self.is_main and (done % self.val_every == 0 or last) and len(self.val_idx):
            self.val = self.evaluate()
            self._log({'step': done, **self.val})
        if done % config.checkpoint_every == 0 and not last:
            self.checkpoint(done, final=False)
        if self.bar is not None:
            self.bar.update(1)
        if self.stopped_by_time and self.is_main:
            self._log({'event': 'time_budget', 'step': done,
                       'elapsed_s': self.elapsed() if self.world == 1 else None, 'time_budget_s': self.budget})

    # -- checkpoints -------------------------------------------------------------------------
    def _summary(self, step_done: int) -> dict:
        config = self.config
        return dict(hand_model_id=self.arrays.hand_model_id, steps=step_done, train_loss=self.last_train_loss,
                    world_size=self.world, batch_size=config.batch_size, device=str(self.device),
                    num_parameters=self.n_params, num_train_samples=len(self.train_idx),
                    num_val_samples=len(self.val_idx),
                    wall_s=round(self.prior_elapsed + time.perf_counter() - self.t0, 1), **self.val,
                    stopped_by_time_budget=self.stopped_by_time, train_config=config.to_dict(),
                    **({'warm_start': self.warm_start} if self.warm_start else {}))

    def checkpoint(self, step_done: int, final: bool) -> None:
        """Rank 0: the resume state, then the EMA checkpoint in out_dir/last (or out_dir/final)."""
        if not self.is_main:
            return
        norm, config = self.norm, self.config
        _atomic_torch_save({'step': step_done, 'model': self.model.state_dict(), 'ema': self.ema.state_dict(),
                            'optimizer': self.opt.state_dict(), 'model_config': self.model_cfg.to_dict(),
                            'train_config': config.to_dict(), 'target_mean': norm.target_mean.cpu(),
                            'target_std': norm.target_std.cpu(), 'cond_stats': norm.cond,
                            'torch_rng_state': torch.get_rng_state(), 'warm_start': self.warm_start,
                            'elapsed_s': self.prior_elapsed + time.perf_counter() - self.t0},
                           self.out_dir / STATE_FILE)
        save_checkpoint(self.out_dir / ('final' if final else 'last'), self.ema,
                        training_summary=self._summary(step_done), schedule_config=config.schedule,
                        target_mean=norm.target_mean.cpu(), target_std=norm.target_std.cpu(),
                        hand_model_id=self.arrays.hand_model_id, bps_params=self.bps_params,
                        bps_basis=corpus_bps_basis(self.corpus), training_data_version=self.arrays.data_version)

    # -- the run -----------------------------------------------------------------------------
    def run(self) -> TrainResult:
        """Train to ``config.steps`` (or the time budget), save last/ and final/, return the result."""
        self._open_outputs()
        steps_done = self.start_step
        if self.budget > 0 and self.start_step < self.config.steps and self.prior_elapsed >= self.budget:
            self.stopped_by_time = True
        for step in range(self.start_step, self.start_step if self.stopped_by_time else self.config.steps):
            lr, gnorm = self.train_step(step)
            steps_done = step + 1
            self._after_step(steps_done, lr, gnorm)
            if self.stopped_by_time:
                break
        return self._finish(steps_done)

    def _finish(self, steps_done: int) -> TrainResult:
        self.checkpoint(steps_done, final=False)
        self.checkpoint(steps_done, final=True)
        wall = time.perf_counter() - self.t0
        if self.bar is not None:
            self.bar.close()
        if self.is_main:
            self._log({'event': 'done', 'step': steps_done, 'wall_s': wall, 'train_loss': self.last_train_loss,
                       **self.val})
            self.log.close()
        if self.world > 1:
            import torch.distributed as dist
            dist.barrier()
        ran = steps_done - self.start_step
        return TrainResult(out_dir=str(self.out_dir), checkpoint=str(self.out_dir / 'final'), steps=steps_done,
                           train_loss=self.last_train_loss, val=self.val, wall_s=wall,
                           steps_per_s=ran / wall if wall > 0 else 0.0, world_size=self.world,
                           num_parameters=self.n_params)


def _warm_start(path: str, meta: dict, model_cfg: DenoiserConfig, hand_model_id: str,
                corpus) -> tuple[dict, Normalization, dict]:
    """(weights, normalisation, provenance) of the checkpoint ``path`` a run starts from
    (``init_from``; ``meta`` its config.json). Its model config, hand model and BPS basis must be this run's; its
    normalisation is kept, so the weights keep their meaning on the new corpus. The provenance
    (its weights' hash, training data and training summary) goes into this run's summary."""
    ckpt = load_checkpoint(path, expected_hand_id=hand_model_id)
    ignore = ('p_drop_shape', 'p_drop_pose')
    saved = {k: v for k, v in ckpt.model_config.to_dict().items() if k not in ignore}
    now = {k: v for k, v in model_cfg.to_dict().items() if k not in ignore}
    if saved != now:
        diff = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k))
        raise ValueError(f'TrainConfig.init_from={path}: its model config differs from this run\'s in {diff}')
    params = corpus_bps_params(corpus)
    if params and {k: ckpt.bps_params.get(k) for k in params} != dict(params):
        raise ValueError(f'TrainConfig.init_from={path}: BPS {ckpt.bps_params} differs from the corpus\'s {params}')
    state = ckpt.model.state_dict()
    cond = {name: state[name].clone() for name in ('bps_mean', 'bps_std', 'rest_mean', 'rest_std',
                                                    'root_distance_mean', 'root_distance_std')}
    prior = {k: v for k, v in ckpt.training_summary.items() if k != 'warm_start'}
    provenance = {'path': str(path), 'weights_sha256': meta.get('weights_sha256'),
                  'training_data_version': ckpt.training_data_version, 'git_revision': ckpt.git_revision,
                  'training_summary': prior}
    return state, Normalization(ckpt.target_mean.cpu(), ckpt.target_std.cpu(), cond), provenance


def contact_rich(corpus, idx: Tensor, min_vcon_pct: float) -> Tensor:
    """The rows of ``idx`` whose corpus V-Con (``quality['vcon_pct']``) is at least
    ``min_vcon_pct``; a clear error when the corpus has no V-Con or nothing is left."""
    quality = corpus_value(corpus, 'quality') or {}
    vcon = quality.get('vcon_pct')
    if vcon is None or not np.isfinite(np.asarray(vcon, np.float64)).any():
        raise ValueError('TrainConfig.min_vcon_pct: the corpus has no per-grasp V-Con '
                         "(quality 'vcon_pct'); build it with this version or set 0")
    keep = torch.from_numpy(np.asarray(vcon, np.float64) >= min_vcon_pct)[idx]
    if not bool(keep.any()):
        raise ValueError(f'TrainConfig.min_vcon_pct={min_vcon_pct}: no training grasp has that much '
                         f'contact (corpus V-Con max {np.nanmax(vcon):.1f} %)')
    return idx[keep]


def _load_corpus(corpus_dir):
    """A corpus directory is read with `core.data.corpus.load_corpus`; an in-memory corpus is used as is."""
    if isinstance(corpus_dir, (str, os.PathLike)):
        from dcgrasp_ros.core.data.corpus import load_corpus
        return load_corpus(corpus_dir)
    return corpus_dir


# --------------------------------------------------------------------------------------------
# Entry point: process group and threads around one Trainer
# --------------------------------------------------------------------------------------------
def _distributed_env() -> tuple[int, int, int]:
    world = int(os.environ.get('WORLD_SIZE', '1'))
    return int(os.environ.get('RANK', '0')), world, int(os.environ.get('LOCAL_RANK', '0'))


def _resolve_device(name: str, local_rank: int) -> torch.device:
    if name == 'auto':
        name = 'cuda' if torch.cuda.is_available() else 'cpu'
    if name.startswith('cuda'):
        if not torch.cuda.is_available():
            raise ValueError(f"device={name!r}: CUDA is not available here; use device='cpu'")
        return torch.device(name if ':' in name else f'cuda:{local_rank}')
    return torch.device('cpu')


def _init_process_group(world: int, device: torch.device) -> bool:
    """Join the env:// process group when WORLD_SIZE > 1; True when this call created it."""
    if world <= 1:
        return False
    import torch.distributed as dist
    created = False
    if not dist.is_initialized():
        dist.init_process_group(backend='nccl' if device.type == 'cuda' else 'gloo', init_method='env://')
        created = True
    if device.type == 'cuda':
        torch.cuda.set_device(device)
    return created


def _set_threads(config: TrainConfig, device: torch.device, world: int) -> None:
    if config.num_threads:
        torch.set_num_threads(config.num_threads)
    elif device.type == 'cpu':
        # auto: the cores per process, but one thread on a busy machine (OpenMP threads that
        # spin-wait on a contended 2-core CPU are several times slower than one thread)
        cores = max(1, (os.cpu_count() or 1) // world)
        busy = hasattr(os, 'getloadavg') and os.getloadavg()[0] > (os.cpu_count() or 1)
        torch.set_num_threads(1 if busy else cores)


def train(config: TrainConfig, corpus_dir, out_dir: str | os.PathLike, resume: bool = True, *,
          progress: bool = True) -> TrainResult:
    """Train (or resume) a denoiser; see the module docstring for what goes into `out_dir`.

    corpus_dir: a corpus directory (read with `core.data.corpus.load_corpus`) or an in-memory
    CorpusArrays-like object (e.g. `synthetic_corpus()`).
    """
    if not isinstance(config, TrainConfig):
        raise ValueError(f'config: {type(config).__name__}: expected a TrainConfig')
    rank, world, local_rank = _distributed_env()
    device = _resolve_device(config.device, local_rank)
    created_pg = _init_process_group(world, device)
    _set_threads(config, device, world)
    try:
        return Trainer(config, corpus_dir, Path(out_dir), resume=resume, progress=progress, rank=rank,
                       world=world, device=device).run()
    finally:
        if created_pg:
            import torch.distributed as dist
            dist.destroy_process_group()
