"""The pipelines a benchmark runs: their configuration (defaults plus the preset's and an
ablation variant's overrides), one warm pipeline per model, and the request of a control set."""
from __future__ import annotations

from dataclasses import fields, replace
import os
import time
from typing import Any, Dict, Iterable, List, Optional, Tuple

import numpy as np

from dcgrasp_ros.core.evaluation.plan import AblationVariant, BenchmarkConfig, Controls

MODELS = ('ours', 'baseline')


def override_dataclass(obj, overrides: Iterable[Tuple[str, Any]], what: str, notes: List[str]):
    """`obj` with the known fields of `overrides` replaced; unknown ones are noted, not applied."""
    names = {f.name for f in fields(obj)}
    ok = {}
    for k, v in overrides:
        if k in names:
            ok[k] = v
        else:
            notes.append(f'{what} has no field {k!r}: override ignored')
    return replace(obj, **ok) if ok else obj


REFINEMENT_PREFIX = 'refinement.'


def parse_pipeline_overrides(items: Iterable[str]) -> Tuple[Tuple[str, Any], ...]:
    """Command-line ``FIELD=VALUE`` items -> ``((field, value), ...)`` for
    ``BenchmarkConfig.pipeline_overrides``. FIELD is a PipelineConfig field or
    ``refinement.FIELD`` of its RefinementConfig (the ROS parameter names); ints, floats and
    ``true``/``false`` are parsed, the rest is text (the configs validate the values).
    ValueError names an unknown field."""
    from dcgrasp_ros.core.pipeline.config import PipelineConfig
    from dcgrasp_ros.core.refinement.config import RefinementConfig
    known = ({f.name for f in fields(PipelineConfig)} - {'refinement'}) | {
        REFINEMENT_PREFIX + f.name for f in fields(RefinementConfig)}
    out = []
    for item in items:
        name, sep, text = str(item).partition('=')
        name = name.strip()
        if not sep or name not in known:
            raise ValueError(f'--set {item!r}: expected FIELD=VALUE with FIELD one of '
                             f'{", ".join(sorted(known))}')
        out.append((name, _override_value(text)))
    return tuple(out)


def _override_value(text: str) -> Any:
    """``true``/``false`` (any case) -> bool, else an int, else a float, else the text."""
    flag = {'true': True, 'false': False}.get(text.strip().lower())
    if flag is not None:
        return flag
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def make_pipeline_config(checkpoint: Optional[str | os.PathLike], device: str, bench: BenchmarkConfig,
                         variant: Optional[AblationVariant] = None, notes: Optional[List[str]] = None,
                         baseline: bool = False):
    """The PipelineConfig a benchmark run uses (defaults, plus the preset's and variant's overrides).
    `checkpoint` None: the refinement-only path."""
    from dcgrasp_ros.core.pipeline.config import NO_CHECKPOINT, PipelineConfig
    notes = [] if notes is None else notes
    cfg = PipelineConfig(checkpoint=str(checkpoint) if checkpoint else NO_CHECKPOINT,
                         device=device, max_points=max(bench.num_points, 32))
    overrides = list(bench.pipeline_overrides)
    cfg = override_dataclass(cfg, [(k, v) for k, v in overrides if not k.startswith(REFINEMENT_PREFIX)],
                             'PipelineConfig', notes)
    ref = override_dataclass(cfg.refinement, [(k[len(REFINEMENT_PREFIX):], v) for k, v in overrides
                                              if k.startswith(REFINEMENT_PREFIX)], 'RefinementConfig', notes)
    if bench.refinement_iterations is not None:
        ref = override_dataclass(ref, [('iterations', bench.refinement_iterations),
                                       ('single_view_iterations', bench.refinement_iterations)],
                                 'RefinementConfig', notes)
    if baseline:
        # the Baseline row is the pose-only model's candidates: refinement would be wasted time
        ref = override_dataclass(ref, [('iterations', 0), ('single_view_iterations', 0), ('min_iterations', 0)],
                                 'RefinementConfig', notes)
    if variant is not None:
        ref = override_dataclass(ref, variant.refinement, 'RefinementConfig', notes)
        cfg = override_dataclass(cfg, variant.pipeline, 'PipelineConfig', notes)
    return replace(cfg, refinement=ref)


def grasp_request(controls: Controls, num_samples: int, seed: int):
    """The pipeline request of one control set."""
    from dcgrasp_ros.core.pipeline.config import GraspRequest
    return GraspRequest(direction=np.asarray(controls.direction, dtype=np.float64),
                        root_distance=float(controls.root_distance),
                        shape=np.asarray(controls.shape, dtype=np.float64),
                        num_samples=int(num_samples), seed=int(seed))


class PipelineSet:
    """One pipeline per model ('ours', 'baseline'), loaded and warmed once; an ablation
    variant is switched in with ``update_config`` (same checkpoint and device)."""

    def __init__(self, config: BenchmarkConfig, checkpoints: Dict[str, Optional[str]], device: str = 'cpu'):
        self.config = config
        self.checkpoints = dict(checkpoints)     # model -> checkpoint directory or None
        self.device = device
        self.load_s: Dict[str, float] = {}
        self._pipelines: Dict[str, Any] = {}
        self._configs: Dict[Tuple, Tuple[Any, List[str]]] = {}

    def loaded(self, model: str) -> bool:
        return model in self._pipelines

    def config_for(self, model: str, variant: Optional[AblationVariant] = None):
        """(PipelineConfig, notes) of a model with a variant applied (built once per pair)."""
        key = (model, variant.name if variant else None)
        if key not in self._configs:
            notes: List[str] = []
            cfg = make_pipeline_config(self.checkpoints.get(model), self.device, self.config, variant, notes,
                                       baseline=model == 'baseline')
            self._configs[key] = (cfg, notes)
        return self._configs[key]

    def pipeline(self, model: str, variant: Optional[AblationVariant] = None):
        """(pipeline, config, notes) of a model with a variant's configuration applied."""
        from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspPipeline
        cfg, notes = self.config_for(model, variant)
        if model not in self._pipelines:
            t0 = time.perf_counter()
            self._pipelines[model] = GraspPipeline(cfg)
            self.load_s[model] = time.perf_counter() - t0
        pipe = self._pipelines[model]
        if pipe.config != cfg:
            pipe.update_config(cfg)
        return pipe, cfg, notes

    def variant(self, name: Optional[str]) -> Optional[AblationVariant]:
        if name is None:
            return None
        for v in self.config.ablation:
            if v.name == name:
                return v
        raise ValueError(f'ablation variant {name!r} unknown')

    def notes(self) -> List[str]:
        """Every configuration note so far, once each, in order."""
        out: List[str] = []
        for _cfg, notes in self._configs.values():
            out.extend(n for n in notes if n not in out)
        return out
