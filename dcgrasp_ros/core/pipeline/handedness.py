"""Left hands: a left grasp is the mirror image of a right grasp on the mirrored object.

The reflection
--------------
``M = diag(-1, 1, 1)``: the plane x = 0 of the cloud frame (any plane would do; this one makes
every mirror a sign flip). :func:`generate_left` mirrors the request's cloud, normals,
direction, viewpoint and support plane, runs the right-hand pipeline on them and mirrors the
result back (:func:`mirror_result`). Because ``M`` is its own inverse, a left grasp on a
mirrored object is exactly the mirror of the right grasp on the original object.

The left hand model
-------------------
The left hand is the mirror of the right hand model: for translation ``t``, pose ``theta``
(16 x 3 axis-angle) and shape ``beta``,

    left(t, theta, beta) = M . right(M t, flip(theta), beta),    flip(a) = (a_x, -a_y, -a_z)

since a rotation ``R`` seen in a mirror is ``M R M``, whose axis-angle is ``flip(a)``: a
reflection maps an axis ``a`` to ``-M a`` (axes are pseudo-vectors) at the same angle. This is
also how MANO's left and right models relate (MANO's left template is its right one with x
negated; the usual left <-> right conversion of MANO pose parameters negates the y and z
axis-angle components of every joint), so a left result's ``pose`` is in MANO's left-hand
convention. Shapes ``beta`` are shared, and so are joint and keypoint names and orders (the
MANO names carry no side; results say ``hand_side``). Mesh faces are the right hand's with
their winding flipped (``faces[:, [0, 2, 1]]``), so that face normals still point out of the
skin. In the left hand's rest frame the fingers point along -x, the palm faces -y and the
thumb lies on -z.

Left wrist frame (robot convention)
-----------------------------------
For a right hand the robot-convention wrist frame is x out of the palm, y to the thumb side,
z along the fingers (``core.hand.conventions``). Mirrored, those three axes form a left-handed
triad, so a left hand's frame is x out of the palm, **y to the little-finger side** (away from
the thumb), z along the fingers: right-handed (``y = z cross x``), the frame of a right robot
hand mirrored across its own x-z plane, as left robot hands usually are. Its rotation is
``R(pose[0]) @ C_L^T`` with :data:`REST_TO_ROBOT_LEFT` ``C_L = [[0,-1,0],[0,0,1],[-1,0,0]]``
(= ``diag(1,-1,1) C M``); equivalently ``T_left = M4 T_right diag(1,-1,1,1)`` for the mirrored
right grasp, and the left ``keypoints_wrist`` are the right ones with y negated.

Invariant under the mirror: metrics, distances (the Distance Profile, root distance, table
clearance, pre-grasp clearance), shapes, ``hand_length_m``, best index, seed, warnings.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import torch

from dcgrasp_ros.core.hand import conventions
from dcgrasp_ros.core.hand.model import HandOutput

__all__ = ['MIRROR', 'REST_TO_ROBOT_LEFT', 'generate_left', 'mirror_points', 'mirror_axis_angle',
           'mirror_plane', 'mirror_faces', 'mirror_request', 'mirror_result', 'check_robot_hand',
           'robot_hand_side',
           'convention_arrays', 'npz_fields', 'hand_forward', 'hand_faces', 'POINT_FIELDS', 'POSE_FIELDS']

MIRROR = np.diag([-1.0, 1.0, 1.0])
"""``M``: the reflection across the plane x = 0 of the cloud frame."""
_FLIP = np.array([1.0, -1.0, -1.0])
"""Axis-angle of ``M R M`` = axis-angle of ``R`` times this."""
REST_TO_ROBOT_LEFT = np.array([[0.0, -1.0, 0.0],
                               [0.0, 0.0, 1.0],
                               [-1.0, 0.0, 0.0]])
"""``C_L``: left-hand rest-frame coordinates -> left robot-wrist-frame coordinates (rows: x out
of the palm = -y, y to the little-finger side = +z, z along the fingers = -x of the rest
frame)."""
POINT_FIELDS = ('hand_vertices', 'init_hand_vertices', 'root', 'direction', 'translation',
                'keypoints', 'requested_direction', 'init_translation', 'pre_grasp_translation',
                'pre_grasp_root', 'viewpoint')
"""``GraspResult`` fields of points or vectors (..., 3): mirrored by ``M``."""
POSE_FIELDS = ('pose', 'init_pose', 'pre_grasp_pose', 'joint_positions',
               'pre_grasp_joint_positions')
"""``GraspResult`` fields of axis-angle triples (..., 3k): each triple flipped."""
HAND_SIDES = ('right', 'left')


def mirror_points(x):
    """Points or vectors ``(..., 3)`` (numpy or torch; None passes) -> their mirror images
    (x negated), a new array of the same kind and dtype."""
    if x is None:
        return None
    if isinstance(x, torch.Tensor):
        out = x.clone()
    else:
        out = np.array(x, copy=True)
        if out.dtype.kind not in 'fc':
            out = out.astype(np.float64)
    if out.shape[-1:] != (3,):
        raise ValueError(f'points must have shape (..., 3), got {tuple(out.shape)}')
    out[..., 0] = -out[..., 0]
    return out


def mirror_axis_angle(aa):
    """Axis-angle rotations ``(..., 3k)`` (numpy; None passes) -> those of ``M R M``: every
    triple ``(a_x, a_y, a_z) -> (a_x, -a_y, -a_z)``."""
    if aa is None:
        return None
    a = np.asarray(aa)
    if a.shape[-1] % 3:
        raise ValueError(f'axis-angle arrays must have a last axis of 3k values, got {a.shape}')
    k = a.shape[-1] // 3
    return (a.reshape(*a.shape[:-1], k, 3) * _FLIP).reshape(a.shape).astype(a.dtype)


def mirror_plane(plane):
    """Plane ``[a, b, c, d]`` (a x + b y + c z + d = 0; None and 'auto' pass) -> its mirror
    ``[-a, b, c, d]`` (the normal keeps pointing away from the table)."""
    if plane is None or isinstance(plane, str):
        return plane
    p = np.array(plane, dtype=np.asarray(plane).dtype if np.asarray(plane).dtype.kind == 'f'
                 else np.float64, copy=True)
    if p.shape != (4,):
        raise ValueError(f'support_plane must have 4 values, got shape {p.shape}')
    p[0] = -p[0]
    return p


def mirror_faces(faces):
    """Triangle faces ``(F, 3)`` -> the same triangles with the winding flipped (normals of a
    mirrored mesh point outwards again)."""
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f'faces must have shape (F, 3), got {f.shape}')
    return f[:, [0, 2, 1]].copy()


def _side(hand_side: str) -> str:
    if hand_side not in HAND_SIDES:
        raise ValueError(f'hand_side={hand_side!r} is invalid; accepted: '
                         f"{', '.join(map(repr, HAND_SIDES))}")
    return hand_side


def robot_hand_side(robot_hand: str | None) -> str | None:
    """The side of a ``robot_hand`` value ('right' or 'left', ``core.robot.spec``), or None for
    'none' (ValueError naming ``robot_hand`` when it is no hand)."""
    if robot_hand in (None, '', 'none'):
        return None
    from dcgrasp_ros.core.robot.spec import robot_hand_spec
    return robot_hand_spec(robot_hand).side


def check_robot_hand(robot_hand: str | None, hand_side: str) -> None:
    """ValueError when the request's hand side is not the configured robot hand's side (a
    robot hand serves the human hands of its own ``side``: ``allegro_right``,
    ``fourier_right`` and user hands by default right, ``allegro_left`` left)."""
    side = _side(hand_side)
    robot_side = robot_hand_side(robot_hand)
    if robot_side is not None and robot_side != side:
        raise ValueError(f'GraspRequest.hand_side={side!r} cannot be served with '
                         f'PipelineConfig.robot_hand={robot_hand!r}, a {robot_side} robot hand; '
                         f'accepted: hand_side {robot_side!r} with this robot hand, a '
                         f'{side} robot hand (e.g. allegro_{side}), or robot_hand \'none\'')


def mirror_request(request):
    """The right-hand request of a left one: direction, viewpoint and support plane mirrored,
    ``hand_side='right'``; everything else (root distance, shape, samples, seed) kept."""
    return dataclasses.replace(request, direction=mirror_points(request.direction),
                               viewpoint=mirror_points(request.viewpoint),
                               support_plane=mirror_plane(request.support_plane),
                               hand_side='right')


def _mirror_field(name: str, value):
    if value is None:
        return None
    if name in POINT_FIELDS:
        return mirror_points(value)
    if name in POSE_FIELDS:
        return mirror_axis_angle(value)
    if name == 'support_plane':
        return mirror_plane(value)
    if name == 'hand_faces':
        return mirror_faces(value)
    raise KeyError(name)


def mirror_result(result, hand_side: str = 'left'):
    """A ``GraspResult`` seen in the mirror ``M`` (a new one; ``result`` is not changed): every
    point, vector and plane mirrored, every axis-angle flipped, faces rewound, the sampled
    direction mirrored, ``hand_side`` set. Distances, metrics, shapes and names are kept."""
    names = (*POINT_FIELDS, *POSE_FIELDS, 'support_plane', 'hand_faces')
    changes = {n: _mirror_field(n, getattr(result, n)) for n in names}
    sampled = dict(result.sampled_controls or {})
    if sampled.get('direction') is not None:
        sampled['direction'] = mirror_points(np.asarray(sampled['direction']))
    return dataclasses.replace(result, **changes, sampled_controls=sampled, hand_side=hand_side)


def generate_left(pipeline, points, normals, request, *, progress=None, _refine_iterations=None):
    """Left-hand grasps for ``request`` (``hand_side='left'``): the right-hand grasps of the
    mirrored cloud and request (``pipeline.generate``), mirrored back. Same seed, same
    progress stages and cancellation as a right-hand request. With a (left) robot hand, the
    pipeline's robot stage runs on the left grasps against the cloud mirrored back
    (``generate(_mirrored_left=True)``), so the robot grasps are never mirrored. ValueError
    when the robot hand is not a left one (:func:`check_robot_hand`)."""
    check_robot_hand(getattr(pipeline.config, 'robot_hand', 'none'), request.hand_side)
    right = pipeline.generate(mirror_points(points), mirror_points(normals),
                              mirror_request(request), progress=progress,
                              _refine_iterations=_refine_iterations, _mirrored_left=True)
    return mirror_result(right, 'left')


def convention_arrays(keypoints, pose, root, hand_side: str = 'right') -> dict[str, np.ndarray]:
    """``core.hand.conventions.convention_arrays`` for either hand: for 'left', the arrays of
    the mirrored (right) grasp mirrored back into the left conventions (module docstring):
    ``keypoints_mediapipe`` mirrored, ``wrist_pose_robot = M4 T diag(1, -1, 1, 1)``,
    ``keypoints_wrist`` with y negated."""
    if _side(hand_side) == 'right':
        return conventions.convention_arrays(keypoints, pose, root)

    def f64(x):
        return np.asarray(x.detach().cpu() if isinstance(x, torch.Tensor) else x, np.float64)
    kp, p, r = f64(keypoints), f64(pose), f64(root)
    right = conventions.convention_arrays(mirror_points(kp), mirror_axis_angle(p), mirror_points(r))
    T = right['wrist_pose_robot'].astype(np.float64)                      # (N, 4, 4)
    T = np.diag([-1.0, 1.0, 1.0, 1.0]) @ T @ np.diag([1.0, -1.0, 1.0, 1.0])
    wrist = right['keypoints_wrist'] * np.array([1.0, -1.0, 1.0], np.float32)
    return {'keypoints_mediapipe': mirror_points(right['keypoints_mediapipe']),
            'keypoints_wrist': wrist.astype(np.float32),
            'wrist_pose_robot': T.astype(np.float32)}


def npz_fields(result) -> dict[str, np.ndarray]:
    """The npz arrays that depend on the hand side: ``hand_side`` and the conventions
    (:func:`convention_arrays` for ``result.hand_side``)."""
    side = str(getattr(result, 'hand_side', 'right') or 'right')
    return {'hand_side': np.asarray(side, dtype=np.str_),
            **convention_arrays(result.keypoints, result.pose, result.root, side)}


def hand_forward(hand, translation, pose, shape, hand_side: str = 'right') -> HandOutput:
    """The posed hand of either side: ``hand(t, pose, shape)`` for 'right'; for 'left' the
    mirror of the right hand at ``(M t, flip(pose))`` (the left hand model). Tensors of the
    hand's dtype; no gradients are taken."""
    _side(hand_side)

    def tensor(x):
        return torch.as_tensor(np.asarray(x, np.float64), dtype=hand.dtype, device=hand.device)
    t, p, s = (np.asarray(x.detach().cpu() if isinstance(x, torch.Tensor) else x, np.float64)
               for x in (translation, pose, shape))
    if hand_side == 'left':
        t, p = mirror_points(t), mirror_axis_angle(p)
    with torch.no_grad():
        out = hand(tensor(t), tensor(p), tensor(s))
    if hand_side == 'right':
        return out
    return HandOutput(vertices=mirror_points(out.vertices), normals=mirror_points(out.normals),
                      joints=mirror_points(out.joints), keypoints=mirror_points(out.keypoints))


def hand_faces(hand, hand_side: str = 'right') -> np.ndarray:
    """The hand mesh's faces ``(F, 3)`` int64 for either side (left: winding flipped)."""
    _side(hand_side)
    faces = hand.faces.detach().cpu().numpy().astype(np.int64)
    return faces if hand_side == 'right' else mirror_faces(faces)
