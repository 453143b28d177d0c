"""A URDF robot description read into plain typed records (``xml.etree``; no ROS needed).

Supported: links with visual / collision geometry (mesh files read by trimesh: .obj, .stl, ...;
boxes, cylinders, spheres), joints of type ``revolute``, ``continuous``, ``prismatic`` and
``fixed`` (with ``origin``, ``axis``, ``limit`` and ``mimic``). ``floating`` and ``planar``
joints are refused. Transforms are 4x4 numpy float64 matrices, metres; an origin's ``rpy`` is
URDF's fixed-axis roll-pitch-yaw, ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.

The robot hands shipped with the package live in ``dcgrasp_ros/robots/<name>/`` (licences in
the repository's NOTICE); :func:`shipped_urdf` finds them by name.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ['Geometry', 'Link', 'Joint', 'URDFModel', 'parse_urdf', 'rpy_matrix', 'origin_matrix',
           'link_mesh', 'shipped_urdf', 'SHIPPED_HANDS', 'ROBOTS_DIR', 'MOVING_TYPES']

ROBOTS_DIR = Path(__file__).resolve().parents[2] / 'robots'
"""``dcgrasp_ros/robots``: the shipped robot hands, one folder each."""
SHIPPED_HANDS = {'allegro_right': 'allegro_right/allegro_hand_right.urdf',
                 'allegro_left': 'allegro_left/allegro_hand_left.urdf',
                 'fourier_right': 'fourier_right/fourier_right_hand_12dof.urdf'}
"""Name -> URDF path under :data:`ROBOTS_DIR`."""
MOVING_TYPES = ('revolute', 'continuous', 'prismatic')
JOINT_TYPES = MOVING_TYPES + ('fixed',)


@dataclass(frozen=True)
class Geometry:
    """One visual or collision element: ``kind`` 'mesh' (``filename`` absolute, ``scale (3,)``),
    'box' (``size (3,)`` edge lengths), 'cylinder' (``size = (radius, length)``, along z) or
    'sphere' (``size = (radius,)``); ``origin (4, 4)`` in the link frame."""
    kind: str
    origin: np.ndarray
    size: tuple = ()
    filename: str | None = None
    scale: tuple = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class Link:
    name: str
    visuals: tuple = ()
    collisions: tuple = ()


@dataclass(frozen=True)
class Joint:
    """``origin (4, 4)``: child frame at zero motion in the parent link's frame; ``axis (3,)``
    unit, in the child frame; ``lower`` / ``upper`` radians or metres (``-inf`` / ``inf`` when
    unlimited); ``mimic``: ``(joint, multiplier, offset)`` or None."""
    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float = -math.inf
    upper: float = math.inf
    mimic: tuple | None = None


@dataclass(frozen=True)
class URDFModel:
    """A parsed URDF. ``joints`` are in topological order (a joint after its parent's joint);
    ``root`` is the one link that is no joint's child."""
    name: str
    links: dict
    joints: tuple
    root: str
    path: Path | None = None
    children: dict = field(default_factory=dict)

    @property
    def actuated_joints(self) -> tuple[Joint, ...]:
        """Moving joints that are not mimic joints: the configuration ``q``'s columns."""
        return tuple(j for j in self.joints if j.type in MOVING_TYPES and j.mimic is None)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.actuated_joints)

    @property
    def link_names(self) -> tuple[str, ...]:
        """Every link, the root first, then in joint (topological) order."""
        return (self.root,) + tuple(j.child for j in self.joints)

    @property
    def joint_limits(self) -> np.ndarray:
        """``(J, 2)`` lower / upper of the actuated joints (``+-inf`` when unlimited)."""
        return np.array([[j.lower, j.upper] for j in self.actuated_joints], np.float64).reshape(-1, 2)

    @property
    def leaf_links(self) -> tuple[str, ...]:
        """Links with no child joint (e.g. a hand's fingertip links), in link order."""
        return tuple(n for n in self.link_names if not self.children.get(n))


def _floats(text: str | None, n: int, default: tuple, what: str) -> tuple:
    if text is None:
        return default
    try:
        vals = tuple(float(v) for v in text.split())
    except ValueError as exc:
        raise ValueError(f'{what}: {text!r} is not {n} numbers') from exc
    if len(vals) != n:
        raise ValueError(f'{what}: {text!r} has {len(vals)} numbers, expected {n}')
    return vals


def rpy_matrix(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z) -> ``(3, 3)``: ``Rz(y) @ Ry(p) @ Rx(r)``."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def origin_matrix(elem: ET.Element | None, what: str) -> np.ndarray:
    """An ``<origin xyz rpy>`` element (or None: identity) -> ``(4, 4)``."""
    T = np.eye(4)
    if elem is None:
        return T
    T[:3, :3] = rpy_matrix(_floats(elem.get('rpy'), 3, (0.0, 0.0, 0.0), f'{what} origin rpy'))
    T[:3, 3] = _floats(elem.get('xyz'), 3, (0.0, 0.0, 0.0), f'{what} origin xyz')
    return T


def _geometry(elem: ET.Element, base: Path, what: str) -> Geometry | None:
    geo = elem.find('geometry')
    shape = None if geo is None or len(geo) == 0 else geo[0]
    if shape is None:
        return None
    origin = origin_matrix(elem.find('origin'), what)
    if shape.tag == 'mesh':
        name = shape.get('filename') or ''
        if name.startswith('package://') or name.startswith('file://'):
            name = name.split('://', 1)[1]
            name = name if name.startswith('/') else name.split('/', 1)[-1]
        scale = _floats(shape.get('scale'), 3, (1.0, 1.0, 1.0), f'{what} mesh scale')
        return Geometry('mesh', origin, filename=str((base / name).resolve()), scale=scale)
    if shape.tag == 'box':
        return Geometry('box', origin, size=_floats(shape.get('size'), 3, None, f'{what} box size'))
    if shape.tag == 'cylinder':
        size = (float(shape.get('radius', 0)), float(shape.get('length', 0)))
        return Geometry('cylinder', origin, size=size)
    if shape.tag == 'sphere':
        return Geometry('sphere', origin, size=(float(shape.get('radius', 0)),))
    raise ValueError(f'{what}: geometry <{shape.tag}> is not supported (mesh, box, cylinder, sphere)')


def _link(elem: ET.Element, base: Path) -> Link:
    name = elem.get('name')
    if not name:
        raise ValueError('a <link> has no name')
    vis = tuple(g for i, e in enumerate(elem.findall('visual'))
                if (g := _geometry(e, base, f'link {name!r} visual {i}')) is not None)
    col = tuple(g for i, e in enumerate(elem.findall('collision'))
                if (g := _geometry(e, base, f'link {name!r} collision {i}')) is not None)
    return Link(name, vis, col)


def _joint(elem: ET.Element) -> Joint:
    name, kind = elem.get('name'), elem.get('type')
    if kind not in JOINT_TYPES:
        raise ValueError(f'joint {name!r}: type {kind!r} is not supported; accepted: {JOINT_TYPES}')
    parent, child = elem.find('parent'), elem.find('child')
    if parent is None or child is None:
        raise ValueError(f'joint {name!r} needs a <parent link> and a <child link>')
    axis = np.asarray(_floats(elem.find('axis').get('xyz') if elem.find('axis') is not None else None,
                              3, (1.0, 0.0, 0.0), f'joint {name!r} axis'))
    if kind != 'fixed':
        norm = np.linalg.norm(axis)
        if norm < 1e-9:
            raise ValueError(f'joint {name!r}: axis {axis.tolist()} has zero length')
        axis = axis / norm
    lower, upper = -math.inf, math.inf
    lim = elem.find('limit')
    if kind in ('revolute', 'prismatic') and lim is not None:
        lower, upper = float(lim.get('lower', 0.0)), float(lim.get('upper', 0.0))
        if lower > upper:
            raise ValueError(f'joint {name!r}: limit lower {lower} > upper {upper}')
    mim = elem.find('mimic')
    mimic = None if mim is None else (mim.get('joint'), float(mim.get('multiplier', 1.0)),
                                      float(mim.get('offset', 0.0)))
    return Joint(name, kind, parent.get('link'), child.get('link'),
                 origin_matrix(elem.find('origin'), f'joint {name!r}'), axis, lower, upper, mimic)


def _topological(joints: list[Joint], links: dict) -> tuple[str, tuple[Joint, ...], dict]:
    children = {n: [] for n in links}
    child_of = {}
    for j in joints:
        for end in (j.parent, j.child):
            if end not in links:
                raise ValueError(f'joint {j.name!r} names the link {end!r}, which is not defined')
        if j.child in child_of:
            raise ValueError(f'link {j.child!r} is the child of two joints '
                             f'({child_of[j.child]!r}, {j.name!r})')
        child_of[j.child] = j.name
        children[j.parent].append(j)
    roots = [n for n in links if n not in child_of]
    if len(roots) != 1:
        raise ValueError(f'a URDF needs exactly one root link (no parent joint); found {roots}')
    order, stack = [], list(reversed(children[roots[0]]))
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children[j.child]))
    if len(order) != len(joints):
        raise ValueError('the joints do not form a tree from the root link (a cycle?)')
    return roots[0], tuple(order), {k: tuple(v) for k, v in children.items()}


def parse_urdf(source: str | Path) -> URDFModel:
    """Read a URDF file (mesh file names resolved against its folder)."""
    path = Path(source).expanduser()
    if not path.is_file():
        raise ValueError(f'URDF file {str(path)!r} does not exist')
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ValueError(f'{path} is not valid XML: {exc}') from exc
    if root.tag != 'robot':
        raise ValueError(f'{path}: the root element is <{root.tag}>, expected <robot>')
    links = {}
    for e in root.findall('link'):
        link = _link(e, path.parent)
        if link.name in links:
            raise ValueError(f'{path}: link {link.name!r} is defined twice')
        links[link.name] = link
    joints = [_joint(e) for e in root.findall('joint')]
    names = {j.name for j in joints}
    for j in joints:
        if j.mimic is not None and j.mimic[0] not in names:
            raise ValueError(f'joint {j.name!r} mimics the unknown joint {j.mimic[0]!r}')
    base, ordered, children = _topological(joints, links)
    return URDFModel(root.get('name', path.stem), links, ordered, base, path, children)


def shipped_urdf(name: str) -> URDFModel:
    """One of the package's robot hands by name (:data:`SHIPPED_HANDS`)."""
    if name not in SHIPPED_HANDS:
        raise ValueError(f'robot hand {name!r} unknown; shipped: {sorted(SHIPPED_HANDS)}')
    return parse_urdf(ROBOTS_DIR / SHIPPED_HANDS[name])


def _geometry_mesh(g: Geometry):
    import trimesh
    if g.kind == 'mesh':
        mesh = trimesh.load(g.filename, force='mesh', process=False)
        mesh = trimesh.Trimesh(np.asarray(mesh.vertices) * np.asarray(g.scale),
                               np.asarray(mesh.faces), process=False)
    elif g.kind == 'box':
        mesh = trimesh.creation.box(extents=g.size)
    elif g.kind == 'cylinder':
        mesh = trimesh.creation.cylinder(radius=g.size[0], height=g.size[1], sections=24)
    else:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=g.size[0])
    mesh.apply_transform(g.origin)
    return mesh


def link_mesh(link: Link, kind: str = 'collision'):
    """The link's ``kind`` ('collision' or 'visual') geometry merged into one ``trimesh.Trimesh``
    in the link frame, or None when the link has none."""
    if kind not in ('collision', 'visual'):
        raise ValueError(f"kind must be 'collision' or 'visual', got {kind!r}")
    import trimesh
    parts = [_geometry_mesh(g) for g in (link.collisions if kind == 'collision' else link.visuals)]
    if not parts:
        return None
    return trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0]
