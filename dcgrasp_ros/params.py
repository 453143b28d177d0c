"""ROS parameters of the grasp node, declared from the typed configuration's field metadata.

Every setting of :class:`~dcgrasp_ros.core.pipeline.PipelineConfig` (and of its nested
:class:`~dcgrasp_ros.core.refinement.RefinementConfig`) becomes a parameter named by its dotted
path (``ddim_steps``, ``refinement.iterations``, ...); the node's own settings are
:class:`NodeConfig` (``num_samples``, ``qos.depth``, ...). Type, description and range of each
parameter come from its :func:`~dcgrasp_ros.core.common.config.setting` declaration, walked by
:func:`~dcgrasp_ros.core.common.config.iter_settings`; ``config/dcgrasp.yaml`` is generated from
the same walk (:func:`defaults_yaml`).

One function, :func:`build_settings`, turns a flat ``{dotted name: value}`` mapping into a
validated, frozen :class:`NodeSettings` (the configs' own validation included). It is used at
start-up and by the set-parameters callback, which validates the whole candidate state before
anything is applied, so an invalid change is refused with the reason and nothing is
half-applied (:class:`ParameterGuard`).
"""
from __future__ import annotations

import dataclasses
import math
import textwrap
import threading
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)

from dcgrasp_ros.core.common.config import SettingInfo, iter_settings, setting, validate
from dcgrasp_ros.core.pipeline.config import MAX_SAMPLES, PipelineConfig
from dcgrasp_ros.requests import MAX_REQUEST_BYTES

PT = ParameterType
VIEWPOINT_MODES = ('frame_origin', 'fixed', 'none')
"""Values of the ``viewpoint_mode`` parameter (see :class:`NodeConfig`)."""


@dataclass(frozen=True)
class QosConfig:
    """QoS of the object_cloud subscription (parameters ``qos.*``)."""

    reliability: str = setting('best_effort', choices=('best_effort', 'reliable'), description="""
        Reliability of the object_cloud subscription. best_effort accepts both best-effort and
        reliable publishers.""")
    depth: int = setting(2, low=1, high=100, description="""
        History depth of the object_cloud subscription.""")

    def __post_init__(self):
        validate(self)


@dataclass(frozen=True)
class NodeConfig:
    """The node's own parameters (not part of the core's config)."""

    num_samples: int = setting(8, low=1, high=MAX_SAMPLES, description="""
        Grasps per request when the request has no num_samples.""")
    max_cloud_points: int = setting(2048, low=32, high=200000, description="""
        Incoming clouds are downsampled (core geometry.downsample, farthest point sampling,
        bounded time) to at most this many points.""")
    max_cloud_age_s: float = setting(30.0, low=0.0, high=1e6, unit='s', description="""
        A request is refused when the latest cloud was received longer ago than this (seconds,
        node clock at reception); 0 disables the check.""")
    queue_length: int = setting(2, low=1, high=64, description="""
        Requests waiting for the worker (besides the one being computed); when full, a request
        gets an immediate busy error.""")
    request_backlog: int = setting(1024, low=1, high=100000, description="""
        Requests taken off grasp_request and not yet validated (the subscription is KEEP_ALL,
        its callback only queues the text); when full, a request gets an immediate busy
        error.""")
    max_request_bytes: int = setting(MAX_REQUEST_BYTES, low=256, high=1048576, unit='bytes',
                                     description="""
        Largest accepted request JSON (UTF-8 bytes), checked before parsing; larger ones get
        an invalid_request error.""")
    viewpoint_mode: str = setting('frame_origin', choices=VIEWPOINT_MODES, description="""
        Sensor position for requests that give no viewpoint: 'frame_origin' (depth drivers
        publish in the camera's optical frame: the sensor is at the origin of the cloud's
        frame), 'fixed' (the viewpoint parameter, cloud frame) or 'none' (complete clouds:
        fused scans, mesh samples). Estimated normals are oriented towards it (given normals
        are kept).""")
    viewpoint: tuple = setting((0.0, 0.0, 0.0), unit='m', description="""
        Sensor position [x, y, z] in the cloud frame for viewpoint_mode 'fixed'.""")
    qos: QosConfig = setting(default_factory=QosConfig, description='QoS of object_cloud.')

    def __post_init__(self):
        validate(self)
        if len(self.viewpoint) != 3:
            raise ValueError(f'NodeConfig.viewpoint={list(self.viewpoint)!r} has '
                             f'{len(self.viewpoint)} values; accepted: [x, y, z] metres')


READ_ONLY = frozenset({'checkpoint', 'hand_model', 'device', 'dtype', 'queue_length',
                       'request_backlog', 'qos.reliability', 'qos.depth', 'robot_hand'})
"""Parameters fixed after start-up (the pipeline, the subscriptions or the publishers use
them: ``robot_hand`` decides whether the grasp/robot_* topics exist)."""


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter."""

    name: str
    """Dotted name (``refinement.iterations``)."""
    default: Any
    """ROS-typed default (None is represented by '' for strings)."""
    type: int
    """rcl_interfaces ParameterType."""
    description: str
    range: tuple | None = None
    """Inclusive (low, high) for numbers, also put in the descriptor."""
    choices: tuple | None = None
    """Accepted strings."""
    read_only: bool = False
    """Fixed after start-up (needs a restart: the pipeline or the subscriptions use it)."""
    path: tuple[str, ...] | None = None
    """Field path in PipelineConfig; None for node-level parameters."""
    none_if_empty: bool = False
    """'' means None in the config (e.g. ``checkpoint``: the shipped weights)."""
    sequence: bool = False
    """An array parameter that maps to a tuple in the config."""
    info: SettingInfo | None = None
    """The setting this parameter declares (range, unit, accepted values)."""

    def accepted(self) -> str:
        return self.info.accepted() if self.info is not None else ''

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(name=self.name, type=self.type, description=self.description,
                                read_only=self.read_only)
        if self.range is not None and self.type == PT.PARAMETER_INTEGER:
            d.integer_range = [IntegerRange(from_value=int(self.range[0]),
                                            to_value=int(self.range[1]), step=1)]
        elif self.range is not None and self.type == PT.PARAMETER_DOUBLE:
            d.floating_point_range = [FloatingPointRange(from_value=float(self.range[0]),
                                                         to_value=float(self.range[1]), step=0.0)]
        constraints = [f'accepted: {self.accepted()}'] if self.accepted() else []
        if self.read_only:
            constraints.append('read-only: set at start-up (--ros-args -p / --params-file)')
        d.additional_constraints = '; '.join(constraints)
        return d


_SCALAR_TYPES = {'bool': PT.PARAMETER_BOOL, 'int': PT.PARAMETER_INTEGER,
                 'float': PT.PARAMETER_DOUBLE, 'str': PT.PARAMETER_STRING,
                 'path': PT.PARAMETER_STRING}


def _spec(info: SettingInfo, path: tuple | None) -> ParamSpec | None:
    """The parameter of one setting; None for kinds a parameter cannot carry."""
    desc = info.description or f'{info.owner.__name__}.{info.name}'
    kw = dict(path=path, read_only=info.path in READ_ONLY, info=info, choices=info.choices)
    default = info.default
    if info.kind in _SCALAR_TYPES and default is None and info.kind in ('str', 'path'):
        return ParamSpec(info.path, '', PT.PARAMETER_STRING, desc, none_if_empty=True, **kw)
    if info.kind in _SCALAR_TYPES and default is not None:
        rng = (info.low, info.high) if info.bounded and info.kind in ('int', 'float') else None
        return ParamSpec(info.path, default, _SCALAR_TYPES[info.kind], desc, range=rng,
                         none_if_empty=info.empty_is_none, **kw)
    if isinstance(default, (tuple, list)) and default:
        if all(isinstance(v, float) for v in default):
            return ParamSpec(info.path, [float(v) for v in default], PT.PARAMETER_DOUBLE_ARRAY,
                             desc, sequence=True, **kw)
        if all(isinstance(v, int) and not isinstance(v, bool) for v in default):
            return ParamSpec(info.path, [int(v) for v in default], PT.PARAMETER_INTEGER_ARRAY,
                             desc, sequence=True, **kw)
    return None  # other kinds (None without a str annotation, dicts, tensors): core default


def config_specs(config_cls=None, *, node_level: bool = False) -> list[ParamSpec]:
    """Specs for every supported setting of ``config_cls`` (default PipelineConfig), recursively
    (dotted names); ``node_level`` specs carry no PipelineConfig path."""
    config_cls = PipelineConfig if config_cls is None else config_cls
    specs = (_spec(info, None if node_level else tuple(info.path.split('.')))
             for info in iter_settings(config_cls))
    return [s for s in specs if s is not None]


NODE_PARAMETERS: tuple[ParamSpec, ...] = tuple(config_specs(NodeConfig, node_level=True))


def all_specs(config_cls=None) -> list[ParamSpec]:
    specs = list(NODE_PARAMETERS) + config_specs(config_cls)
    names = [s.name for s in specs]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise RuntimeError(f'parameter names declared twice: {sorted(dup)}')
    return specs


@dataclass(frozen=True)
class NodeSettings:
    """Everything the node reads from its parameters, validated, immutable."""

    pipeline: Any
    """PipelineConfig."""
    num_samples: int
    max_cloud_points: int
    max_cloud_age_s: float
    queue_length: int
    request_backlog: int
    max_request_bytes: int
    qos_reliability: str
    qos_depth: int
    values: Mapping[str, Any]
    """The flat parameter values these settings were built from."""
    viewpoint_mode: str = 'frame_origin'
    viewpoint: tuple = (0.0, 0.0, 0.0)

    @property
    def robot_hand(self) -> str:
        """The pipeline's robot hand ('none', a shipped hand's name, a spec .json or a .urdf)."""
        return str(getattr(self.pipeline, 'robot_hand', 'none') or 'none')

    def default_viewpoint(self):
        """The viewpoint (3,) of a request that gives none, or None (``viewpoint_mode``)."""
        import numpy as np
        if self.viewpoint_mode == 'none':
            return None
        return np.zeros(3) if self.viewpoint_mode == 'frame_origin' else np.asarray(
            self.viewpoint, dtype=np.float64)


def _check_type(spec: ParamSpec, value):
    """The value in its ROS type's Python form; ValueError naming the parameter otherwise."""
    t = spec.type
    if t == PT.PARAMETER_BOOL and not isinstance(value, bool):
        raise ValueError(f'{spec.name}: {value!r} is not a bool')
    if t == PT.PARAMETER_INTEGER and (isinstance(value, bool) or not isinstance(value, int)):
        raise ValueError(f'{spec.name}: {value!r} is not an integer')
    if t == PT.PARAMETER_DOUBLE:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f'{spec.name}: {value!r} is not a number (write floats as 1.0)')
        if not math.isfinite(value):
            raise ValueError(f'{spec.name}: {value!r} is not finite')
        return float(value)
    if t == PT.PARAMETER_STRING and not isinstance(value, str):
        raise ValueError(f'{spec.name}: {value!r} is not a string')
    if spec.sequence:
        value = tuple(value)
        if t == PT.PARAMETER_DOUBLE_ARRAY and not all(math.isfinite(float(v)) for v in value):
            raise ValueError(f'{spec.name}: {list(value)!r} has non-finite entries')
    return value


def _check_value(spec: ParamSpec, value):
    """The value converted to its config form; ValueError naming the parameter, the value and
    what is accepted otherwise (the setting's own range and choices)."""
    value = _check_type(spec, value)
    if spec.none_if_empty and value == '':
        return None
    info = spec.info
    if info is None or not info.declared or spec.sequence:
        return value
    bad_choice = info.choices is not None and value not in info.choices
    if bad_choice or (spec.type in (PT.PARAMETER_INTEGER, PT.PARAMETER_DOUBLE)
                      and not info.in_range(value)):
        raise ValueError(f'{spec.name}: {value!r} is out of range; accepted: {info.accepted()}')
    return value


def _build_dataclass(cls, values: Mapping[tuple, Any], path: tuple = ()):
    kwargs = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        fpath = path + (f.name,)
        nested = f.default_factory if f.default_factory is not dataclasses.MISSING else None
        if isinstance(nested, type) and dataclasses.is_dataclass(nested):
            kwargs[f.name] = _build_dataclass(nested, values, fpath)
        elif fpath in values:
            kwargs[f.name] = values[fpath]
    return cls(**kwargs)


def build_settings(values: Mapping[str, Any], specs: Sequence[ParamSpec] | None = None,
                   config_cls=None) -> NodeSettings:
    """Validated settings from flat parameter values (missing names take their defaults).

    Raises ValueError naming the parameter, the value and the accepted range. The configs are
    built by their own constructors, so their validation applies too.
    """
    config_cls = PipelineConfig if config_cls is None else config_cls
    specs = all_specs(config_cls) if specs is None else specs
    by_name = {s.name: s for s in specs}
    unknown = set(values) - set(by_name)
    if unknown:
        raise ValueError(f'unknown parameter(s): {", ".join(sorted(unknown))}')
    merged = {s.name: values.get(s.name, s.default) for s in specs}
    converted = {n: _check_value(by_name[n], v) for n, v in merged.items()}
    pipeline_values = {by_name[n].path: v for n, v in converted.items() if by_name[n].path}
    node_values = {tuple(n.split('.')): v for n, v in converted.items() if not by_name[n].path}
    try:
        config = _build_dataclass(config_cls, pipeline_values)
        node = _build_dataclass(NodeConfig, node_values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'invalid configuration: {exc}') from None
    return NodeSettings(pipeline=config, num_samples=node.num_samples,
                        max_cloud_points=node.max_cloud_points,
                        max_cloud_age_s=node.max_cloud_age_s, queue_length=node.queue_length,
                        request_backlog=node.request_backlog,
                        max_request_bytes=node.max_request_bytes,
                        qos_reliability=node.qos.reliability, qos_depth=node.qos.depth,
                        values=dict(merged), viewpoint_mode=node.viewpoint_mode,
                        viewpoint=tuple(node.viewpoint))


def _parameter_value(param) -> Any:
    value = param.value
    if isinstance(value, (list, tuple)) or type(value).__name__ == 'array':
        return list(value)
    return value


class ParameterGuard:
    """Declares the node's parameters and keeps :attr:`settings` consistent with them.

    The on-set callback validates the whole candidate state (current values overlaid with the
    requested changes) with :func:`build_settings` and hands it to ``on_change`` (which may
    refuse with ValueError); on success the new frozen settings replace the old ones in one
    assignment, otherwise the change is refused with the reason and nothing changes.
    ``set_parameters_atomically`` validates its whole list at once; ``set_parameters`` (and
    ``ros2 param set``) one parameter at a time.
    """

    def __init__(self, node, config_cls=None,
                 on_change: Callable[[NodeSettings], None] | None = None):
        self._config_cls = config_cls
        self._specs = all_specs(config_cls)
        self._by_name = {s.name: s for s in self._specs}
        self._lock = threading.Lock()
        self._on_change = on_change
        node.declare_parameters('', [(s.name, s.default, s.descriptor()) for s in self._specs])
        values = {s.name: _parameter_value(node.get_parameter(s.name)) for s in self._specs}
        self.settings: NodeSettings = build_settings(values, self._specs, config_cls)
        node.add_on_set_parameters_callback(self._on_set)

    @property
    def specs(self) -> list[ParamSpec]:
        return list(self._specs)

    def _candidate(self, params) -> dict:
        """Current values overlaid with ``params``; ValueError for unknown or read-only ones."""
        values = dict(self.settings.values)
        for p in params:
            if p.name not in self._by_name:
                raise ValueError(f'{p.name}: not a parameter of this node')
            if self._by_name[p.name].read_only and _parameter_value(p) != values[p.name]:
                raise ValueError(f'{p.name} is read-only; restart the node to change it')
            values[p.name] = _parameter_value(p)
        return values

    def _on_set(self, params) -> SetParametersResult:
        with self._lock:
            try:
                settings = build_settings(self._candidate(params), self._specs, self._config_cls)
                if self._on_change is not None:
                    self._on_change(settings)  # e.g. GraspPipeline.update_config; may refuse
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            self.settings = settings
        return SetParametersResult(successful=True)


# --------------------------------------------------------------------------- config/dcgrasp.yaml

def settings_to_yaml_dict(settings: NodeSettings, node_name: str = 'dcgrasp') -> dict:
    """``{node_name: {ros__parameters: {...}}}`` of the settings (nested by dotted names)."""
    params: dict = {}
    for name, value in settings.values.items():
        d = params
        parts = name.split('.')
        for part in parts[:-1]:
            d = d.setdefault(part, {})
        d[parts[-1]] = list(value) if isinstance(value, tuple) else value
    return {node_name: {'ros__parameters': params}}


def _yaml_scalar(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        r = repr(v)
        if 'e' in r and '.' not in r.split('e')[0]:  # 1e-09 -> 1.0e-09 (a float for YAML 1.1)
            m, e = r.split('e')
            r = f'{m}.0e{e}'
        return r
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return "'" + v.replace("'", "''") + "'"
    if isinstance(v, (list, tuple)):
        return '[' + ', '.join(_yaml_scalar(x) for x in v) + ']'
    raise TypeError(f'cannot write {v!r} as a parameter')


def _yaml_header(node_name: str) -> list[str]:
    return [f'# Defaults of the grasp node (node name `{node_name}`). Load with',
            '#   ros2 run dcgrasp_ros grasp_node --ros-args --params-file config/dcgrasp.yaml',
            '# Every parameter is declared with a type, description and range (`ros2 param '
            'describe', f'# /{node_name} NAME`); floats are written as 1.0, never 1. Nested '
            'keys are the dotted', '# parameter names (refinement.iterations). Read-only ones '
            'need a restart.',
            "# checkpoint: '' = the shipped weights (refinement-only path when none ship), "
            "'none' =", '# force the refinement-only path, else a checkpoint directory.',
            '# Generated from the configs\' field metadata by `dcgrasp config --write`; '
            'do not edit.', f'{node_name}:', '  ros__parameters:']


def _yaml_entry(spec: ParamSpec, opened: list[str]) -> tuple[list[str], list[str]]:
    """The lines of one parameter (parent keys not yet open, comment, value) and the parent
    keys open after it."""
    lines = []
    parts = spec.name.split('.')
    for depth, part in enumerate(parts[:-1]):
        if opened[:depth + 1] != parts[:depth + 1]:
            lines.append('    ' + '  ' * depth + f'{part}:')
    ind = '    ' + '  ' * (len(parts) - 1)
    desc = spec.description + (' [read-only]' if spec.read_only else '')
    if spec.accepted():
        desc += f' Accepted: {spec.accepted()}.'
    lines += [f'{ind}# {line}' for line in textwrap.wrap(desc, 92 - len(ind), break_on_hyphens=False)]
    lines.append(f'{ind}{parts[-1]}: {_yaml_scalar(spec.default)}')
    return lines, parts[:-1]


def defaults_yaml(node_name: str = 'dcgrasp') -> str:
    """``config/dcgrasp.yaml``: every parameter's default, with its description and accepted
    values as a comment. Regenerate with ``dcgrasp config --write``."""
    specs = all_specs()
    groups = [
        ('Node', [s for s in specs if s.path is None and '.' not in s.name]),
        ('QoS of the object_cloud subscription', [s for s in specs if s.name.startswith('qos.')]),
        ('Pipeline (core.pipeline.PipelineConfig)', [s for s in specs if s.path and len(s.path) == 1]),
        ('Nested configs (e.g. core.refinement.RefinementConfig, paper Sec. 3.3)',
         [s for s in specs if s.path and len(s.path) > 1]),
    ]
    lines = _yaml_header(node_name)
    for title, group in groups:
        lines.append(f'    # --- {title}')
        opened: list[str] = []
        for spec in group:
            entry, opened = _yaml_entry(spec, opened)
            lines += entry
    return '\n'.join(lines) + '\n'


__all__ = ['ParamSpec', 'NodeSettings', 'NodeConfig', 'QosConfig', 'NODE_PARAMETERS', 'VIEWPOINT_MODES',
           'READ_ONLY', 'config_specs', 'all_specs', 'build_settings', 'ParameterGuard',
           'settings_to_yaml_dict', 'defaults_yaml']

if __name__ == '__main__':
    import sys
    sys.stdout.write(defaults_yaml())
