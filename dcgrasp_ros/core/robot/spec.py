"""Retargeting specs: how a URDF hand corresponds to the human hand.

A :class:`RobotHandSpec` names, for one URDF hand, its ``side`` ('right', the default, or
'left': which human hands it serves), the link that carries the wrist, the robot-convention
wrist axes in that link's frame (right hands: x out of the palm, y to the thumb side, z along
the fingers, ``core.hand.conventions``; left hands: x out of the palm, y to the little-finger
side, z along the fingers, the frame ``C_L`` of ``core.pipeline.handedness``, i.e. a right
robot hand's frame mirrored across its own x-z plane), which robot link origins correspond to which
human keypoints (fingertips, weight 1; one middle joint per finger, weight
:data:`MIDDLE_WEIGHT`) and which robot links make each human hand segment (the palm and the
three segments of every finger: ``palm``, ``index1`` ... ``thumb3``, the MANO joint names; a
segment without robot links, e.g. Allegro's missing pinky, is left out of the refinement).

``robot_hand`` (``PipelineConfig``) accepts a shipped hand's name (:data:`ROBOT_HANDS`), a
retargeting spec JSON file, or a URDF file with its spec beside it (``<name>.retarget.json``
next to ``<name>.urdf``). The JSON::

    {"urdf": "my_hand.urdf",                 # relative to the JSON's folder (or absolute)
     "side": "right",                        # optional: "right" (default) or "left"
     "wrist_link": "palm_link",
     "wrist_axes": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],   # rows: robot x, y, z in the link frame
     "fingertips": {"thumb": "thumb_tip", "index": "index_tip", ...},      # at least middle
     "middles": {"thumb3": "thumb_distal", "index2": "index_middle", ...}, # optional
     "segments": {"palm": ["palm_link"], "index1": ["index_proximal"], ...}} # optional
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dcgrasp_ros.core.common.constants import FINGERTIP_ORDER, JOINT_NAMES, KEYPOINT_NAMES
from dcgrasp_ros.core.robot.urdf import SHIPPED_HANDS, URDFModel, parse_urdf, shipped_urdf

__all__ = ['RobotHandSpec', 'ROBOT_HANDS', 'MIDDLE_WEIGHT', 'SPEC_SUFFIX', 'robot_hand_spec',
           'load_spec', 'SEGMENT_NAMES', 'SIDES']

MIDDLE_WEIGHT = 0.25
"""Weight of the one middle joint per finger (fingertips weigh 1)."""
SPEC_SUFFIX = '.retarget.json'
"""A user URDF ``hand.urdf`` has its spec in ``hand.retarget.json`` beside it."""
SEGMENT_NAMES = ('palm',) + JOINT_NAMES[1:]
"""Human hand segments, in MANO joint order (segment i is moved by joint i; 'palm' = wrist)."""
SIDES = ('right', 'left')
"""A robot hand's ``side``: the human hands (``GraspRequest.hand_side``) it serves."""


@dataclass(frozen=True)
class RobotHandSpec:
    """``urdf``: a shipped hand's name or a URDF path; ``wrist_link``; ``wrist_axes (3, 3)``:
    rows = the robot-convention x, y, z axes in the wrist link's frame; ``pairs``: (human
    keypoint name, robot link name, weight) per matched point (fingertips end in ``_tip``);
    ``segments``: (human segment name, robot link names) pairs; ``side``: 'right' or 'left'
    (module docstring)."""
    name: str
    urdf: str
    wrist_link: str
    wrist_axes: tuple
    pairs: tuple
    segments: tuple = ()
    side: str = 'right'

    def load(self) -> URDFModel:
        return shipped_urdf(self.urdf) if self.urdf in SHIPPED_HANDS else parse_urdf(self.urdf)

    def check(self, model: URDFModel) -> None:
        """Every named link exists and the wrist axes are a rotation (ValueError otherwise)."""
        where = f'robot hand spec {self.name!r}'
        if self.side not in SIDES:
            raise ValueError(f'{where}: side={self.side!r} is invalid; accepted: '
                             f"{', '.join(map(repr, SIDES))}")
        links = set(model.link_names)
        named = [self.wrist_link] + [p[1] for p in self.pairs] + [n for _, s in self.segments for n in s]
        missing = sorted({n for n in named if n not in links})
        if missing:
            raise ValueError(f'{where}: links {missing} are not in the URDF {model.name!r}; '
                             f'its links: {list(model.link_names)}')
        axes = np.asarray(self.wrist_axes, float)
        if axes.shape != (3, 3) or not np.allclose(axes @ axes.T, np.eye(3), atol=1e-6) \
                or np.linalg.det(axes) < 0:
            raise ValueError(f'{where}: wrist_axes must be 3 orthonormal right-handed rows, '
                             f'got {axes.tolist()}')
        bad = [h for h, _, _ in self.pairs if h not in KEYPOINT_NAMES]
        if bad or 'middle_tip' not in [h for h, _, _ in self.pairs]:
            raise ValueError(f'{where}: keypoints {bad} unknown or no middle fingertip; accepted '
                             f'keypoints: {list(KEYPOINT_NAMES)} (fingertips: {FINGERTIP_ORDER})')


def _pairs(tips: dict, middles: dict) -> tuple:
    out = tuple((f'{f}_tip', link, 1.0) for f, link in tips.items())
    return out + tuple((name, link, MIDDLE_WEIGHT) for name, link in middles.items())


def _allegro_fingers(side: str) -> dict:
    """Human finger -> first Allegro joint number. The left URDF is the right one mirrored
    across its x-z plane with the finger names kept, so its finger 8 (beside the thumb, -y) is
    the index finger and its finger 0 the ring finger."""
    return {'index': 0, 'middle': 4, 'ring': 8} if side == 'right' else \
        {'index': 8, 'middle': 4, 'ring': 0}


def _allegro(side: str) -> 'RobotHandSpec':
    """The dex-urdf Allegro hand of one side: 4 fingers (no pinky); its base frame is already
    that side's robot convention (right: y to the thumb, left: y to the little-finger side)."""
    f = _allegro_fingers(side)
    return RobotHandSpec(
        f'allegro_{side}', f'allegro_{side}', 'wrist', ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
        _pairs({'thumb': 'link_15.0_tip', **{n: f'link_{j + 3}.0_tip' for n, j in f.items()}},
               {'thumb3': 'link_15.0', **{f'{n}2': f'link_{j + 2}.0' for n, j in f.items()}}),
        _allegro_segments(f), side)


def _allegro_segments(fingers: dict) -> tuple:
    out = [('palm', ('base_link',))]
    for f, j in fingers.items():
        out += [(f'{f}1', (f'link_{j}.0', f'link_{j + 1}.0')), (f'{f}2', (f'link_{j + 2}.0',)),
                (f'{f}3', (f'link_{j + 3}.0', f'link_{j + 3}.0_tip'))]
    out += [('thumb1', ('link_12.0', 'link_13.0')), ('thumb2', ('link_14.0',)),
            ('thumb3', ('link_15.0', 'link_15.0_tip'))]
    return tuple(out)


def _fourier_segments() -> tuple:
    out = [('palm', ('R_hand_base_link',)), ('thumb1', ('R_thumb_proximal_yaw_link',)),
           ('thumb2', ('R_thumb_proximal_pitch_link',)), ('thumb3', ('R_thumb_distal_link',))]
    for f in ('index', 'middle', 'ring', 'pinky'):
        first = ('R_index_metacarpal_link', 'R_index_proximal_link') if f == 'index' \
            else (f'R_{f}_proximal_link',)
        out += [(f'{f}1', first), (f'{f}2', (f'R_{f}_intermediate_link',)),
                (f'{f}3', (f'R_{f}_intermediate_link',))]
    return tuple(out)


ROBOT_HANDS = {
    'allegro_right': _allegro('right'),
    'allegro_left': _allegro('left'),
    # Fourier: fingers along -z, thumb side +x, palm facing +y of R_hand_base_link
    'fourier_right': RobotHandSpec(
        'fourier_right', 'fourier_right', 'R_hand_base_link', ((0, 1, 0), (1, 0, 0), (0, 0, -1)),
        _pairs({f: f'R_{f}_tip_link' for f in ('thumb', 'index', 'middle', 'ring', 'pinky')},
               {'thumb3': 'R_thumb_distal_link', 'index2': 'R_index_intermediate_link',
                'middle2': 'R_middle_intermediate_link', 'ring2': 'R_ring_intermediate_link',
                'pinky2': 'R_pinky_intermediate_link'}),
        _fourier_segments()),
}
"""The shipped hands' specs (wrist axes checked by tests/test_robot_hand.py from the geometry)."""


def _field(data: dict, key: str, where: str, kind):
    if key not in data or not isinstance(data[key], kind):
        raise ValueError(f'{where}: "{key}" is missing or not a {kind.__name__}')
    return data[key]


def load_spec(path: str | Path) -> RobotHandSpec:
    """A retargeting spec JSON (module docstring); its ``urdf`` is resolved against its folder."""
    path = Path(path).expanduser()
    where = f'robot_hand spec {str(path)!r}'
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f'{where} cannot be read as JSON: {exc}') from exc
    if not isinstance(data, dict):
        raise ValueError(f'{where}: expected a JSON object')
    urdf = Path(_field(data, 'urdf', where, str))
    urdf = urdf if urdf.is_absolute() else (path.parent / urdf)
    tips = _field(data, 'fingertips', where, dict)
    side = data.get('side', 'right')
    if side not in SIDES:
        raise ValueError(f'{where}: "side" must be one of {list(SIDES)}, got {side!r}')
    segments = data.get('segments', {})
    if not isinstance(segments, dict) or any(s not in SEGMENT_NAMES for s in segments):
        raise ValueError(f'{where}: "segments" must map segment names {list(SEGMENT_NAMES)} '
                         'to lists of link names')
    return RobotHandSpec(str(path), str(urdf.resolve()), _field(data, 'wrist_link', where, str),
                         tuple(tuple(float(v) for v in row)
                               for row in _field(data, 'wrist_axes', where, list)),
                         _pairs(tips, data.get('middles', {})),
                         tuple((k, tuple(v)) for k, v in segments.items()), side)


def robot_hand_spec(value: str) -> RobotHandSpec:
    """The spec of a ``robot_hand`` value: a shipped name, a spec JSON, or a URDF with
    ``<stem>.retarget.json`` beside it (ValueError naming ``robot_hand`` otherwise)."""
    if value in ROBOT_HANDS:
        return ROBOT_HANDS[value]
    accepted = (f"accepted: 'none', {', '.join(repr(n) for n in sorted(ROBOT_HANDS))}, a "
                f"retargeting spec .json, or a .urdf with its '<name>{SPEC_SUFFIX}' beside it")
    path = Path(str(value)).expanduser()
    if path.suffix.lower() == '.json' and path.is_file():
        return load_spec(path)
    if path.suffix.lower() == '.urdf' and path.is_file():
        spec = path.with_name(path.stem + SPEC_SUFFIX)
        if not spec.is_file():
            raise ValueError(f'robot_hand={str(value)!r}: the URDF has no retargeting spec '
                             f'{spec.name!r} beside it; {accepted}')
        loaded = load_spec(spec)
        if Path(loaded.urdf) != path.resolve():
            loaded = dataclasses.replace(loaded, urdf=str(path.resolve()))
        return loaded
    raise ValueError(f'robot_hand={str(value)!r} is not a shipped hand nor an existing file; {accepted}')
