"""Benchmark planning: the protocol's configuration (objects, scales, samples, controls,
studies, ablation variants, speed settings), the control-signal sampling, the named random
streams, and the list of pipeline requests (jobs) a quality run makes.

Controls (paper: "sampled from a normal distribution"): direction uniform over the unit sphere
(a normalised N(0, I_3) draw); root distance r ~ N(8 cm, 1.5 cm) clipped to [4, 12] cm (8 cm: the
centre of the paper's Table 3 range; Table 1's caption prints "7 mm", read as the mean of a
sampled r); shape beta ~ N(0, I_10), or U[-3, 3]^10 in the extreme-shape study (Table 4). One
control set serves ``samples_per_request`` grasps (one pipeline request, as the node is used).

Seeds are fixed: every stream derives from ``(seed, name of the cell)`` through crc32, so a
cell's numbers do not depend on which other cells ran.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace
import math
from typing import Any, List, Optional, Tuple
import zlib

import numpy as np

from dcgrasp_ros.core.evaluation.eval_objects import TRAINING_LIKE, UNSEEN
from dcgrasp_ros.core.evaluation.records import jsonable

TRAINING_LIKE_OBJECTS = TRAINING_LIKE
UNSEEN_OBJECTS = UNSEEN


@dataclass(frozen=True)
class ControlSampling:
    """How control signals are drawn (see the module docstring)."""

    direction: str = 'sphere'                  # uniform over the unit sphere
    root_distance_mean_m: float = 0.08
    root_distance_std_m: float = 0.015
    root_distance_min_m: float = 0.04
    root_distance_max_m: float = 0.12
    fixed_root_distance_m: Optional[float] = None  # Table 3: every request at this r
    shape: str = 'normal'                      # 'normal': N(0, I); 'uniform': U[-b, b]
    shape_bound: float = 3.0

    def __post_init__(self):
        if self.direction != 'sphere':
            raise ValueError(f"ControlSampling.direction={self.direction!r}: expected 'sphere'")
        if self.shape not in ('normal', 'uniform'):
            raise ValueError(f"ControlSampling.shape={self.shape!r}: expected 'normal' or 'uniform'")
        if not 0.0 < self.root_distance_min_m <= self.root_distance_max_m <= 0.5:
            raise ValueError('ControlSampling root-distance range '
                             f'[{self.root_distance_min_m}, {self.root_distance_max_m}] m: expected '
                             '0 < min <= max <= 0.5')
        if self.root_distance_std_m < 0:
            raise ValueError(f'ControlSampling.root_distance_std_m={self.root_distance_std_m}: expected >= 0')
        if self.fixed_root_distance_m is not None and not 0.0 < self.fixed_root_distance_m <= 0.5:
            raise ValueError(f'ControlSampling.fixed_root_distance_m={self.fixed_root_distance_m}: '
                             'expected in (0, 0.5] m')
        if not self.shape_bound > 0:
            raise ValueError(f'ControlSampling.shape_bound={self.shape_bound}: expected > 0')


@dataclass(frozen=True)
class Controls:
    direction: np.ndarray       # (3,) unit
    root_distance: float        # metres
    shape: np.ndarray           # (10,)

    def to_json(self) -> dict:
        return {'direction': [float(x) for x in self.direction],
                'root_distance_m': float(self.root_distance),
                'shape': [float(x) for x in self.shape]}


def sample_controls(count: int, sampling: ControlSampling, rng: np.random.Generator,
                    num_betas: int = 10) -> List[Controls]:
    """`count` control sets drawn as the protocol says (module docstring)."""
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f'count={count!r}: expected an int >= 1')
    out = []
    for _ in range(count):
        d = rng.standard_normal(3)                              # d: (3,) isotropic
        while np.linalg.norm(d) < 1e-6:
            d = rng.standard_normal(3)
        d = d / np.linalg.norm(d)                               # uniform on S^2
        if sampling.fixed_root_distance_m is not None:
            r = float(sampling.fixed_root_distance_m)
        else:
            r = float(np.clip(rng.normal(sampling.root_distance_mean_m, sampling.root_distance_std_m),
                              sampling.root_distance_min_m, sampling.root_distance_max_m))
        if sampling.shape == 'normal':
            beta = rng.standard_normal(num_betas)              # beta: (10,) ~ N(0, I)
        else:
            beta = rng.uniform(-sampling.shape_bound, sampling.shape_bound, num_betas)
        out.append(Controls(direction=d, root_distance=r, shape=beta))
    return out


@dataclass(frozen=True)
class AblationVariant:
    """A named change of the pipeline configuration. `refinement` and `pipeline` hold field
    overrides of RefinementConfig and PipelineConfig; unknown fields are reported, not applied."""

    name: str
    refinement: Tuple[Tuple[str, Any], ...] = ()
    pipeline: Tuple[Tuple[str, Any], ...] = ()
    needs_model: bool = False

    def to_json(self) -> dict:
        return {'name': self.name, 'refinement': dict(self.refinement),
                'pipeline': dict(self.pipeline), 'needs_model': self.needs_model}


def default_ablation(quick: bool = False) -> Tuple[AblationVariant, ...]:
    """The design choices of Sec. 3: delta, each loss term, guidance scales, DP guidance, DDIM steps."""
    variants = [
        AblationVariant('default'),
        AblationVariant('delta=500', refinement=(('delta', 500.0),)),
        AblationVariant('delta=50000', refinement=(('delta', 50000.0),)),
        AblationVariant('no L_ge', refinement=(('w_ge', 0.0),)),
        AblationVariant('no L_root', refinement=(('w_root', 0.0),)),
        AblationVariant('no L_reg', refinement=(('w_reg', 0.0),)),
        AblationVariant('no L_col', refinement=(('w_col', 0.0),)),
        AblationVariant('no joint limits', refinement=(('w_limit', 0.0),)),
        AblationVariant('guidance 1/1', pipeline=(('guidance_shape', 1.0), ('guidance_pose', 1.0)), needs_model=True),
        AblationVariant('guidance 1/3', pipeline=(('guidance_shape', 1.0), ('guidance_pose', 3.0)), needs_model=True),
        AblationVariant('guidance 3/1', pipeline=(('guidance_shape', 3.0), ('guidance_pose', 1.0)), needs_model=True),
        AblationVariant('DP guidance off', pipeline=(('dp_guidance', False),), needs_model=True),
        AblationVariant('DP guidance on', pipeline=(('dp_guidance', True),), needs_model=True),
        AblationVariant('DDIM 10', pipeline=(('ddim_steps', 10),), needs_model=True),
        AblationVariant('DDIM 50', pipeline=(('ddim_steps', 50),), needs_model=True),
    ]
    if quick:
        keep = ('default', 'delta=500', 'no L_col', 'DP guidance off', 'DDIM 10')
        variants = [v for v in variants if v.name in keep]
    return tuple(variants)


@dataclass(frozen=True)
class SpeedConfig:
    num_samples: Tuple[int, ...] = (1, 8, 32)
    cloud_sizes: Tuple[int, ...] = (1_000, 10_000, 100_000, 1_000_000)
    ddim_steps: Tuple[int, ...] = (10, 25, 50, 100)
    repeats: int = 7              # medians of 3 moved by 40 % on this shared 2-core CPU
    repeats_large: int = 2        # for clouds of >= 100k points
    reference_samples: int = 8    # N of the cloud-size and DDIM-step measurements
    object_name: str = 'mug'


@dataclass(frozen=True)
class BenchmarkConfig:
    preset: str = 'full'
    training_like: Tuple[str, ...] = TRAINING_LIKE_OBJECTS
    unseen: Tuple[str, ...] = UNSEEN_OBJECTS
    scales_training_like: Tuple[float, ...] = (0.7, 0.8, 0.9, 1.1, 1.2)
    scales_unseen: Tuple[float, ...] = (0.7, 0.8, 0.9, 1.0, 1.1, 1.2)
    samples_per_cell: int = 64
    samples_per_request: int = 8
    num_points: int = 2048
    controls: ControlSampling = ControlSampling()
    # Table 3 and Table 4 (Ours only, as the paper's tables), at one scale over all objects
    root_distances_m: Tuple[float, ...] = (0.05, 0.08, 0.11)
    study_scale: float = 1.0
    study_objects: Optional[Tuple[str, ...]] = None   # None: training_like + unseen
    study_samples: int = 64
    # ablation on a reduced sample set
    ablation: Tuple[AblationVariant, ...] = default_ablation()
    ablation_objects: Tuple[str, ...] = ('mug', 'apple')
    ablation_scale: float = 1.0
    ablation_samples: int = 16
    # slow metrics on a subset
    expensive_per_request: int = 1
    simulation: bool = True
    intersection_volume: bool = True
    # refinement iterations override (quick preset); None keeps the pipeline default
    refinement_iterations: Optional[int] = None
    # PipelineConfig field overrides for every model, e.g. (('ddim_steps', 4),); () = defaults
    pipeline_overrides: Tuple[Tuple[str, Any], ...] = ()
    seed: int = 0
    time_budget_s: Optional[float] = 7200.0
    speed: SpeedConfig = SpeedConfig()
    gallery_scale: float = 1.0

    def __post_init__(self):
        for name in ('samples_per_cell', 'samples_per_request', 'study_samples', 'ablation_samples',
                     'num_points'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f'BenchmarkConfig.{name}={v!r}: expected an int >= 1')
        if self.expensive_per_request < 0:
            raise ValueError(f'BenchmarkConfig.expensive_per_request={self.expensive_per_request}: expected >= 0')
        if not self.training_like and not self.unseen:
            raise ValueError('BenchmarkConfig: training_like and unseen are both empty; name at least one object')

    @property
    def objects(self) -> Tuple[str, ...]:
        return tuple(self.training_like) + tuple(self.unseen)

    def study_object_list(self) -> Tuple[str, ...]:
        return tuple(self.study_objects) if self.study_objects is not None else self.objects

    def requests_per(self, samples: int) -> int:
        return max(1, math.ceil(samples / self.samples_per_request))

    def to_json(self) -> dict:
        return jsonable(self)


def full_config() -> BenchmarkConfig:
    return BenchmarkConfig()


def quick_config() -> BenchmarkConfig:
    """Minutes on a 2-core CPU: one object per group, two scales, 4 samples, fewer iterations."""
    return BenchmarkConfig(
        preset='quick', training_like=('mug',), unseen=('apple',),
        scales_training_like=(0.8, 1.2), scales_unseen=(0.8, 1.2),
        samples_per_cell=4, samples_per_request=4, root_distances_m=(0.05, 0.08, 0.11),
        study_objects=('mug', 'apple'), study_samples=4,
        ablation=default_ablation(quick=True), ablation_objects=('mug',), ablation_samples=4,
        expensive_per_request=1, refinement_iterations=40, time_budget_s=None,
        speed=SpeedConfig(num_samples=(1, 8), cloud_sizes=(1_000, 10_000), ddim_steps=(10, 25),
                          repeats=1, repeats_large=1))


# --------------------------------------------------------------------------------------
# named random streams
# --------------------------------------------------------------------------------------
def stream_seed(seed: int, *names) -> int:
    """A 31-bit seed for one named stream: stable across runs, independent of the run order."""
    key = '/'.join(str(n) for n in names).encode()
    return (zlib.crc32(key) ^ (int(seed) * 0x9E3779B1)) & 0x7FFFFFFF


def rng_for(seed: int, *names) -> np.random.Generator:
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, stream_seed(seed, *names)])


def object_group(name: str, config: BenchmarkConfig) -> str:
    """'training_like' or 'unseen': the config's grouping, else the evaluation set's."""
    if name in config.training_like:
        return 'training_like'
    if name in config.unseen:
        return 'unseen'
    return 'training_like' if name in TRAINING_LIKE else 'unseen'


def unknown_fields(variant: AblationVariant) -> List[str]:
    """The override names of a variant that RefinementConfig / PipelineConfig do not have."""
    from dcgrasp_ros.core.pipeline.config import PipelineConfig
    from dcgrasp_ros.core.refinement.config import RefinementConfig
    ref = {f.name for f in fields(RefinementConfig)}
    pip = {f.name for f in fields(PipelineConfig)}
    return [k for k, _ in variant.refinement if k not in ref] + [k for k, _ in variant.pipeline if k not in pip]


# --------------------------------------------------------------------------------------
# jobs
# --------------------------------------------------------------------------------------
@dataclass
class Job:
    """One pipeline request of the quality protocol."""

    study: str                  # 'scales' | 'root_distance' | 'shape' | 'ablation'
    model: str                  # 'ours' | 'baseline'
    object: str
    scale: float
    request: int
    controls: Controls
    num_samples: int
    seed: int
    variant: Optional[str] = None
    shape_mode: str = 'normal'
    fixed_root_distance_m: Optional[float] = None


def plan_jobs(config: BenchmarkConfig, *, with_baseline: bool, with_model: bool,
              samples_per_cell: Optional[int] = None, study_samples: Optional[int] = None,
              skipped: Optional[List[dict]] = None) -> List[Job]:
    """Every request of the quality protocol, in run order, with its controls and seed."""
    spc = samples_per_cell or config.samples_per_cell
    sts = study_samples or config.study_samples
    spr = config.samples_per_request
    jobs: List[Job] = []

    def _cell(study, obj, scale, total, controls_key, *, models, variant=None, shape_mode='normal',
              fixed_r=None):
        sampling = replace(config.controls, shape=shape_mode, fixed_root_distance_m=fixed_r)
        n_req = config.requests_per(total)
        ctrl = sample_controls(n_req, sampling, rng_for(config.seed, 'controls', *controls_key))
        for i in range(n_req):
            n = min(spr, total - i * spr)
            seed = stream_seed(config.seed, 'request', *controls_key, i)
            for model in models:
                jobs.append(Job(study=study, model=model, object=obj, scale=float(scale), request=i,
                                controls=ctrl[i], num_samples=n, seed=seed, variant=variant,
                                shape_mode=shape_mode, fixed_root_distance_m=fixed_r))

    models = ('ours', 'baseline') if with_baseline else ('ours',)
    for obj in config.training_like:
        for s in config.scales_training_like:
            _cell('scales', obj, s, spc, ('scales', obj, f'{s:.3f}'), models=models)
    for obj in config.unseen:
        for s in config.scales_unseen:
            _cell('scales', obj, s, spc, ('scales', obj, f'{s:.3f}'), models=models)
    for r in config.root_distances_m:
        for obj in config.study_object_list():
            # same directions and shapes for every r: only the requested distance differs
            _cell('root_distance', obj, config.study_scale, sts, ('study', obj, f'{config.study_scale:.3f}'),
                  models=('ours',), fixed_r=float(r))
    for mode in ('normal', 'uniform'):
        for obj in config.study_object_list():
            _cell('shape', obj, config.study_scale, sts, ('shape', mode, obj, f'{config.study_scale:.3f}'),
                  models=('ours',), shape_mode=mode)
    for v in config.ablation:
        if v.needs_model and not with_model:
            if skipped is not None:
                skipped.append({'name': v.name, 'reason': 'needs the diffusion model (refinement-only path)'})
            continue
        for obj in config.ablation_objects:
            # identical controls and seeds for every variant (paired comparison)
            _cell('ablation', obj, config.ablation_scale, config.ablation_samples,
                  ('ablation', obj, f'{config.ablation_scale:.3f}'), models=('ours',), variant=v.name)
    return jobs
