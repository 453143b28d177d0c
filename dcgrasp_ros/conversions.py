"""Pure conversions between ROS messages, numpy arrays and the grasp-result JSON.

No function here calls ``rclpy.init`` or needs a graph: everything is a plain function of its
arguments, testable without ROS running. The one import for the node and the client:

- :func:`pointcloud2_to_arrays` / :func:`arrays_to_pointcloud2`: PointCloud2 <-> (P, 3) arrays
  (in :mod:`dcgrasp_ros.pointcloud`, re-exported here).
- :func:`parse_request`, :class:`RequestError`, :func:`validate_result`: the request JSON,
  validated against the schema generated from ``core.pipeline.GraspRequest`` (in
  :mod:`dcgrasp_ros.requests`, re-exported here).
- :func:`result_to_dict`, :func:`error_result_dict`: the ``grasp/result`` JSON
  (``msg_schemas/grasp_result.schema.json``).
- :func:`result_to_joint_state`, :func:`result_to_marker`, :func:`result_to_marker_array`,
  :func:`result_to_wrist_pose`: the typed messages of the best grasp / of all grasps.
- :func:`load_schema`: the JSON schemas, from the package, the source tree or the ament share
  directory (:mod:`dcgrasp_ros.requests`).
"""
from __future__ import annotations

import json
import math
from typing import Any, Mapping

import numpy as np

from geometry_msgs.msg import Point, PoseStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from dcgrasp_ros.pointcloud import arrays_to_pointcloud2, as_time, pointcloud2_to_arrays
from dcgrasp_ros.requests import (PACKAGE, REQUEST_SCHEMA, RESULT_SCHEMA, RequestError,
                                  load_schema, parse_grasp_request, parse_request,
                                  schema_dirs, validate_result)

MARKER_NS = 'dcgrasp'
BEST_RULE = ('lowest max penetration, then lowest weighted distance-profile error '
             '(GraspPipeline best_index)')

# --------------------------------------------------------------------------- results

def _get(result, name, default=None):
    if isinstance(result, Mapping):
        return result.get(name, default)
    return getattr(result, name, default)


def _np(x) -> np.ndarray:
    if x is None:
        return None
    if hasattr(x, 'detach'):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _clean(x, ndigits: int = 7):
    """JSON-safe nested lists: numpy/torch -> lists, non-finite floats -> None, rounded."""
    if hasattr(x, 'detach'):
        x = x.detach().cpu().numpy()
    if isinstance(x, np.ndarray):
        return _clean(x.tolist(), ndigits)
    if isinstance(x, (list, tuple)):
        return [_clean(v, ndigits) for v in x]
    if isinstance(x, Mapping):
        return {str(k): _clean(v, ndigits) for k, v in x.items()}
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return round(x, ndigits) if math.isfinite(x) else None
    if x is None or isinstance(x, str):
        return x
    return str(x)


def stamp_dict(stamp) -> dict:
    t = as_time(stamp)
    return {'sec': int(t.sec), 'nanosec': int(t.nanosec)}


def error_result_dict(request_id: str, error: str, error_code: str, *, frame_id: str = '',
                      stamp=None) -> dict:
    """The ``grasp/result`` JSON for a request that could not be answered."""
    return {'request_id': request_id if isinstance(request_id, str) else '', 'status': 'error',
            'error': str(error), 'error_code': error_code, 'frame_id': frame_id,
            'stamp': stamp_dict(stamp)}


def joint_position_names(result, hand=None) -> list[str]:
    """Names of ``joint_positions`` columns (the JointState names).

    The result's ``joint_position_names`` (or ``joint_names``) when they match K, else the hand
    model's joint names, expanded to ``<joint>_x/_y/_z`` when K is three times their count.
    """
    k = _np(_get(result, 'joint_positions')).shape[-1]
    candidates = [_get(result, 'joint_position_names'), _get(result, 'joint_names')]
    if hand is not None:
        candidates.append(getattr(hand, 'joint_names', None))
    for names in candidates:
        if names is None:
            continue
        names = [str(n) for n in names]
        if len(names) == k:
            return names
        if 3 * len(names) == k:
            return [f'{n}_{a}' for n in names for a in 'xyz']
    return [f'joint_{i}' for i in range(k)]


def best_index(result) -> int:
    idx = _get(result, 'best_index')
    return int(idx) if idx is not None else 0


def axis_angle_to_quaternion(aa) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of an axis-angle vector (radians); stable near 0."""
    aa = np.asarray(aa, dtype=np.float64).reshape(3)
    angle = float(np.linalg.norm(aa))
    half = 0.5 * angle
    # sin(half)/angle, with its Taylor series near zero.
    k = 0.5 - angle * angle / 48.0 if angle < 1e-6 else math.sin(half) / angle
    x, y, z = (aa * k).tolist()
    return (x, y, z, math.cos(half))


def _metrics_row(metrics) -> dict:
    """One grasp's metrics as a dict: a ``GraspQuality`` (``as_dict``, field order) or a
    mapping."""
    return metrics.as_dict() if hasattr(metrics, 'as_dict') else dict(metrics)


PRE_GRASP_JSON = {'translation': 'pre_grasp_translation', 'pose': 'pre_grasp_pose',
                  'root': 'pre_grasp_root', 'joint_positions': 'pre_grasp_joint_positions',
                  'clearance_m': 'pre_grasp_clearance_m', 'clear': 'pre_grasp_clear'}
"""Keys of a grasp's ``pre_grasp`` JSON object -> the GraspResult array each comes from."""


def _pre_grasp_dict(result, i: int) -> dict | None:
    """The ``pre_grasp`` object of grasp ``i`` (None when the result has no pre-grasp)."""
    if _get(result, 'pre_grasp_translation') is None:
        return None
    out = {key: _np(_get(result, name))[i] for key, name in PRE_GRASP_JSON.items()}
    out['wrist_orientation'] = list(axis_angle_to_quaternion(out['pose'][0]))
    out['retreat_m'] = _get(result, 'pre_grasp_retreat_m')
    return out


def pre_grasp_fields(grasps: list[dict]) -> dict:
    """GraspResult keyword arguments of the pre-grasps of a result JSON's ``grasps`` (empty
    when a grasp has none): the inverse of the ``pre_grasp`` objects."""
    if not grasps or not all(isinstance(g.get('pre_grasp'), Mapping) for g in grasps):
        return {}
    out = {name: np.asarray([g['pre_grasp'][key] for g in grasps],
                            np.bool_ if key == 'clear' else np.float32)
           for key, name in PRE_GRASP_JSON.items()}
    out['pre_grasp_retreat_m'] = grasps[0]['pre_grasp'].get('retreat_m')
    return out


def hand_side(result) -> str:
    """'right' or 'left': the hand a result's grasps are for (``GraspResult.hand_side``)."""
    return str(_get(result, 'hand_side') or 'right')


def matrix_quaternions(T) -> np.ndarray:
    """``T (N, 4, 4)`` (or ``(N, 3, 3)``) rigid transforms -> ``(N, 4)`` unit quaternions x, y,
    z, w of their rotations (``core.common.rotation.matrix_to_quaternion``)."""
    import torch

    from dcgrasp_ros.core.common.rotation import matrix_to_quaternion
    R = torch.from_numpy(np.asarray(T, np.float64)[:, :3, :3].copy())      # (N, 3, 3)
    return np.roll(matrix_to_quaternion(R).numpy(), -1, axis=-1)          # (N, 4) x, y, z, w


def convention_arrays(result) -> dict | None:
    """The human-hand conventions of a result's grasps for its hand side
    (``core.pipeline.handedness.convention_arrays``), or None without keypoints/pose/root."""
    from dcgrasp_ros.core.pipeline.handedness import convention_arrays as arrays
    kp, pose, root = (_np(_get(result, k)) for k in ('keypoints', 'pose', 'root'))
    if kp is None or pose is None or root is None:
        return None
    return arrays(kp, pose.reshape(len(root), -1, 3), root, hand_side(result))


def _hand_convention_dicts(result) -> list[dict]:
    """Per grasp, the human-hand conventions (``core.hand.conventions``; left hands:
    ``core.pipeline.handedness``): ``keypoints_mediapipe``, ``keypoints_wrist``,
    ``wrist_pose_robot`` (position + quaternion x, y, z, w) and ``hand_length_m`` when the
    result has it; empty when the result lacks keypoints/pose/root."""
    arrs = convention_arrays(result)
    if arrs is None:
        return []
    T = arrs['wrist_pose_robot'].astype(np.float64)                       # (N, 4, 4)
    xyzw = matrix_quaternions(T)                                          # (N, 4)
    length = _np(_get(result, 'hand_length_m'))                           # (N,) or None
    out = []
    for i in range(len(T)):
        d = {'keypoints_mediapipe': arrs['keypoints_mediapipe'][i],
             'keypoints_wrist': arrs['keypoints_wrist'][i],
             'wrist_pose_robot': {'position': T[i, :3, 3], 'orientation': xyzw[i]}}
        if length is not None:
            d['hand_length_m'] = float(length[i])
        out.append(d)
    return out


ROBOT_METRIC_KEYS = ('max_penetration_m', 'fingertips_in_contact', 'fingertip_error_m',
                     'joint_limit_violation', 'refined')
"""The robot-hand metrics of ``core.robot.grasps.RobotGrasps.metrics`` (others pass through)."""


def robot_fields(result) -> dict | None:
    """The result JSON's top-level ``robot`` object (what all grasps share: ``hand``,
    ``joint_names``, ``fingertip_names``, ``mesh_kind``, ``timings``), or None without a robot
    hand."""
    robot = _get(result, 'robot')
    if robot is None:
        return None
    return {'hand': str(robot.hand), 'joint_names': [str(n) for n in robot.joint_names],
            'fingertip_names': [str(n) for n in robot.fingertip_names],
            'mesh_kind': str(robot.mesh_kind),
            'timings': {k: float(v) for k, v in dict(robot.timings or {}).items()}}


def _robot_grasp_dicts(result) -> list[dict]:
    """Per grasp, its ``robot`` object: ``joint_positions`` (order of ``robot.joint_names``),
    ``base_pose`` (position, quaternion x, y, z, w), ``fingertips`` and ``metrics``; the mesh is
    left out (``grasp/robot_marker`` and the npz carry it). Empty without a robot hand."""
    robot = _get(result, 'robot')
    if robot is None:
        return []
    T = np.asarray(robot.base_pose, np.float64)                           # (N, 4, 4)
    xyzw = matrix_quaternions(T)                                          # (N, 4)
    q, tips = _np(robot.joint_positions), _np(robot.fingertips)           # (N, J), (N, T, 3)
    metrics = list(robot.metrics or [])
    return [{'joint_positions': q[i],
             'base_pose': {'position': T[i, :3, 3], 'orientation': xyzw[i]},
             'fingertips': tips[i],
             'metrics': dict(metrics[i]) if i < len(metrics) else {}} for i in range(len(T))]


def _vector_or_none(x):
    """A result's scene vector as a list, or None when absent or NaN."""
    arr = _np(x)
    return None if arr is None or not np.isfinite(arr).all() else arr.astype(np.float64)


def scene_fields(result) -> dict:
    """The result JSON's ``viewpoint``, ``support_plane`` (null when absent),
    ``support_plane_mode`` and ``warnings`` (``core.pipeline.scene``)."""
    return {'viewpoint': _vector_or_none(_get(result, 'viewpoint')),
            'support_plane': _vector_or_none(_get(result, 'support_plane')),
            'support_plane_mode': str(_get(result, 'support_plane_mode') or 'none'),
            'warnings': [str(w) for w in (_get(result, 'warnings') or [])]}


def _grasp_dicts(result) -> list[dict]:
    """The ``grasps`` array of the result JSON: one object per grasp of ``result``."""
    translation = _np(_get(result, 'translation'))          # (N, 3)
    pose = _np(_get(result, 'pose')).reshape(len(translation), -1, 3)  # (N, 16, 3)
    shape = _np(_get(result, 'shape'))                      # (N, 10)
    root = _np(_get(result, 'root'))                        # (N, 3)
    direction = _np(_get(result, 'direction'))              # (N, 3)
    keypoints = _np(_get(result, 'keypoints'))              # (N, 21, 3)
    joint_positions = _np(_get(result, 'joint_positions'))  # (N, K)
    profile = _np(_get(result, 'distance_profile'))         # (N, k) or None
    root_dist = _np(_get(result, 'root_distance'))          # (N,) or None
    init_t = _np(_get(result, 'init_translation'))
    init_p = _np(_get(result, 'init_pose'))
    metrics = _get(result, 'metrics') or [{} for _ in range(len(translation))]
    clearance = _np(_get(result, 'table_clearance'))        # (N,) or None
    conventions = _hand_convention_dicts(result)
    robot = _robot_grasp_dicts(result)
    grasps = []
    for i in range(len(translation)):
        m = _metrics_row(metrics[i]) if i < len(metrics) else {}
        r_i = float(root_dist[i]) if root_dist is not None else m.get(
            'root_distance', m.get('r', m.get('root_distance_m')))
        g = {
            'index': i,
            'translation': translation[i],
            'pose': pose[i],
            'shape': shape[i],
            'root': root[i],
            'wrist_orientation': list(axis_angle_to_quaternion(pose[i, 0])),
            'direction': direction[i],
            'root_distance': r_i,
            'keypoints': keypoints[i],
            'joint_positions': joint_positions[i],
            'metrics': {k: v for k, v in m.items()
                        if not isinstance(v, (list, tuple, dict, np.ndarray)) or np.ndim(v) == 0},
        }
        if profile is not None:
            g['distance_profile'] = profile[i]
        if init_t is not None and init_p is not None:
            g['init_translation'] = init_t[i]
            g['init_pose'] = init_p[i].reshape(-1, 3)
        if clearance is not None:
            g['table_clearance'] = clearance[i]
        pre = _pre_grasp_dict(result, i)
        if pre is not None:
            g['pre_grasp'] = pre
        if conventions:
            g.update(conventions[i])
        if robot:
            g['robot'] = robot[i]
        grasps.append(g)
    return grasps


def result_to_dict(result, *, request_id: str, frame_id: str, stamp, hand=None,
                   request=None, num_cloud_points: int | None = None,
                   extra_timings: Mapping[str, float] | None = None) -> dict:
    """The ``grasp/result`` JSON (status ok) of a GraspResult, in the cloud's frame.

    ``request``: the GraspRequest (or a mapping) whose controls are echoed under
    ``requested``; ``hand``: the HandModel (joint names, id). The per-grasp ``metrics`` are
    ``GraspQuality.as_dict()`` (or the mappings of a GraspResult-shaped record).
    """
    req = {}
    if request is not None:
        for name in ('direction', 'root_distance', 'shape', 'num_samples', 'seed', 'hand_side'):
            req[name] = _get(request, name)
        req['hand_side'] = req['hand_side'] or 'right'
    hand_joint_names = list(getattr(hand, 'joint_names', None) or _get(result, 'joint_names') or [])
    timings = {k: float(v) for k, v in dict(_get(result, 'timings') or {}).items()}
    timings.update({k: float(v) for k, v in dict(extra_timings or {}).items()})
    out = {
        'request_id': request_id,
        'status': 'ok',
        'error': None,
        'error_code': None,
        'frame_id': frame_id,
        'stamp': stamp_dict(stamp),
        'hand_id': str(getattr(hand, 'hand_id', None) or _get(result, 'hand_id') or ''),
        'joint_names': hand_joint_names,
        'joint_position_names': joint_position_names(result, hand),
        'best_index': best_index(result),
        'best_rule': BEST_RULE,
        'requested': req,
        'requested_direction': _np(_get(result, 'requested_direction')),
        'requested_root_distance': _get(result, 'requested_root_distance'),
        'generator': _get(result, 'generator'),
        'seed': _get(result, 'seed'),
        'sampled_controls': dict(_get(result, 'sampled_controls') or {}),
        'grasps': _grasp_dicts(result),
        'timings': timings,
        'hand_side': hand_side(result),
        'robot': robot_fields(result),
        **scene_fields(result),
    }
    try:
        from dcgrasp_ros.core.common.constants import KEYPOINT_NAMES
        from dcgrasp_ros.core.hand.conventions import MEDIAPIPE_KEYPOINT_NAMES
        out['keypoint_names'] = list(KEYPOINT_NAMES)
        out['keypoint_names_mediapipe'] = list(MEDIAPIPE_KEYPOINT_NAMES)
    except ImportError:  # pragma: no cover - constants always ship with the package
        pass
    if num_cloud_points is not None:
        out['num_cloud_points'] = int(num_cloud_points)
    return _clean(out)


def dumps(result_dict: Mapping[str, Any]) -> str:
    """Strict JSON text (no NaN/Infinity tokens)."""
    return json.dumps(_clean(result_dict), allow_nan=False, separators=(',', ':'))


def _header(frame_id: str, stamp) -> Header:
    return Header(frame_id=frame_id, stamp=as_time(stamp))


def result_to_joint_state(result, frame_id: str, stamp, hand=None,
                          index: int | None = None) -> JointState:
    """JointState of grasp ``index`` (default: the best), names from the hand model."""
    i = best_index(result) if index is None else index
    positions = _np(_get(result, 'joint_positions'))[i].astype(np.float64)  # (K,)
    msg = JointState()
    msg.header = _header(frame_id, stamp)
    msg.name = joint_position_names(result, hand)
    msg.position = positions.tolist()
    return msg


def _hand_faces(result, hand=None) -> np.ndarray:
    faces = _get(result, 'hand_faces')
    if faces is None and hand is not None:
        faces = hand.faces
    if faces is None:
        raise ValueError('hand_faces: the result has no hand_faces and no hand model was given')
    return _np(faces).astype(np.int64)


def _triangle_points(vertices: np.ndarray, faces: np.ndarray) -> list[Point]:
    tri = vertices[faces.reshape(-1)].astype(np.float64)  # (F*3, 3) metres
    return [Point(x=x, y=y, z=z) for x, y, z in tri.tolist()]


BEST_COLOR = (0.93, 0.72, 0.60, 0.95)
OTHER_COLOR = (0.55, 0.65, 0.85, 0.45)


def result_to_marker(result, frame_id: str, stamp, hand=None, index: int | None = None,
                     marker_id: int = 0, color=BEST_COLOR, ns: str = MARKER_NS,
                     points: list | None = None) -> Marker:
    """TRIANGLE_LIST marker of a grasp's refined hand mesh, metres, in the cloud frame.

    ``points``: the grasp's triangle corners when already built (they are shared, not copied).
    """
    i = best_index(result) if index is None else index
    msg = Marker()
    msg.header = _header(frame_id, stamp)
    msg.ns = ns
    msg.id = int(marker_id)
    msg.type = Marker.TRIANGLE_LIST
    msg.action = Marker.ADD
    msg.pose.orientation.w = 1.0
    msg.scale.x = msg.scale.y = msg.scale.z = 1.0
    msg.color = ColorRGBA(r=color[0], g=color[1], b=color[2], a=color[3])
    msg.frame_locked = False
    if points is None:
        vertices = _np(_get(result, 'hand_vertices'))[i]  # (S, 3) metres
        points = _triangle_points(vertices, _hand_faces(result, hand))
    msg.points = points
    return msg


def result_to_marker_array(result, frame_id: str, stamp, hand=None,
                           ns: str = f'{MARKER_NS}_samples') -> MarkerArray:
    """DELETEALL followed by one TRIANGLE_LIST per sample (id = sample index); best highlighted."""
    best = best_index(result)
    clear = Marker()
    clear.header = _header(frame_id, stamp)
    clear.ns = ns
    clear.action = Marker.DELETEALL
    markers = [clear]
    faces = _hand_faces(result, hand)
    vertices = _np(_get(result, 'hand_vertices'))  # (N, S, 3) metres
    for i in range(len(vertices)):
        markers.append(result_to_marker(
            result, frame_id, stamp, hand, index=i, marker_id=i,
            color=BEST_COLOR if i == best else OTHER_COLOR, ns=ns,
            points=_triangle_points(vertices[i], faces)))
    return MarkerArray(markers=markers)


def result_to_markers(result, frame_id: str, stamp, hand=None) -> tuple[Marker, MarkerArray]:
    """(best-grasp Marker, all-samples MarkerArray), each mesh's triangles built once."""
    array = result_to_marker_array(result, frame_id, stamp, hand)
    best = result_to_marker(result, frame_id, stamp, hand,
                            points=array.markers[1 + best_index(result)].points)
    return best, array


def result_to_wrist_pose(result, frame_id: str, stamp, index: int | None = None) -> PoseStamped:
    """Wrist (root joint) position and global orientation of a grasp (default: the best)."""
    i = best_index(result) if index is None else index
    root = _np(_get(result, 'root'))[i].astype(np.float64)                     # (3,) m
    aa = _np(_get(result, 'pose')).reshape(-1, 16, 3)[i, 0].astype(np.float64)  # (3,) rad
    msg = PoseStamped()
    msg.header = _header(frame_id, stamp)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = root.tolist()
    q = axis_angle_to_quaternion(aa)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = q
    return msg


ROBOT_COLOR = (0.55, 0.58, 0.62, 0.95)


def _robot_of(result):
    """The result's ``RobotGrasps``; ValueError when it has none (no robot hand configured)."""
    robot = _get(result, 'robot')
    if robot is None:
        raise ValueError('result.robot: the result has no robot-hand grasps (the robot_hand '
                         "parameter is 'none')")
    return robot


def result_to_robot_joint_state(result, frame_id: str, stamp,
                                index: int | None = None) -> JointState:
    """JointState of grasp ``index``'s robot hand (default: the best grasp): the URDF names of
    the actuated joints and their positions (radians; metres for prismatic joints)."""
    robot = _robot_of(result)
    i = best_index(result) if index is None else index
    msg = JointState()
    msg.header = _header(frame_id, stamp)
    msg.name = [str(n) for n in robot.joint_names]
    msg.position = _np(robot.joint_positions)[i].astype(np.float64).tolist()
    return msg


def result_to_robot_marker(result, frame_id: str, stamp, index: int | None = None,
                           marker_id: int = 0, ns: str = f'{MARKER_NS}_robot') -> Marker:
    """TRIANGLE_LIST marker of grasp ``index``'s posed robot hand (its merged ``mesh_kind``
    mesh), metres, cloud frame (default: the best grasp)."""
    robot = _robot_of(result)
    i = best_index(result) if index is None else index
    vertices = _np(robot.vertices)[i]                                    # (V, 3) metres
    return result_to_marker(result, frame_id, stamp, index=i, marker_id=marker_id,
                            color=ROBOT_COLOR, ns=ns,
                            points=_triangle_points(vertices, _np(robot.faces).astype(np.int64)))


def result_to_robot_base_pose(result, frame_id: str, stamp,
                              index: int | None = None) -> PoseStamped:
    """Pose of grasp ``index``'s URDF root link (default: the best grasp)."""
    robot = _robot_of(result)
    i = best_index(result) if index is None else index
    T = np.asarray(robot.base_pose, np.float64)[i:i + 1]                 # (1, 4, 4)
    msg = PoseStamped()
    msg.header = _header(frame_id, stamp)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = T[0, :3, 3].tolist()
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = matrix_quaternions(T)[0].tolist()
    return msg


__all__ = [
    'result_to_robot_joint_state', 'result_to_robot_marker', 'result_to_robot_base_pose',
    'robot_fields', 'hand_side', 'convention_arrays', 'matrix_quaternions', 'ROBOT_METRIC_KEYS',
    'pointcloud2_to_arrays', 'arrays_to_pointcloud2', 'load_schema', 'schema_dirs',
    'result_to_dict', 'error_result_dict', 'dumps', 'result_to_joint_state',
    'result_to_marker', 'result_to_marker_array', 'result_to_markers', 'result_to_wrist_pose',
    'axis_angle_to_quaternion', 'joint_position_names', 'best_index', 'stamp_dict',
    'pre_grasp_fields', 'PRE_GRASP_JSON', 'scene_fields',
    'parse_request', 'parse_grasp_request', 'RequestError', 'validate_result', 'as_time',
    'PACKAGE', 'REQUEST_SCHEMA', 'RESULT_SCHEMA',
]

