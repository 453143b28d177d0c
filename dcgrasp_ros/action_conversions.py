"""Pure conversions for the ``generate_grasps`` action (dcgrasp_interfaces/action/GenerateGrasps):
a goal into a validated :class:`GraspRequest`, a :class:`GraspResult` into the typed result with
its ``Grasp[]``, error results and feedback. No graph, no node: plain functions of their
arguments.

Every field is built with the type and size its message declares (``float`` for float64,
fixed-size arrays of exactly their length), so the messages also pass
``ROS_PYTHON_CHECK_FIELDS=1``.
"""
from __future__ import annotations

import math
import re

import numpy as np

from geometry_msgs.msg import Point, Pose, Vector3
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from dcgrasp_interfaces.action import GenerateGrasps
from dcgrasp_interfaces.msg import Grasp

from dcgrasp_ros.conversions import (axis_angle_to_quaternion, convention_arrays, hand_side,
                                     joint_position_names, matrix_quaternions)
from dcgrasp_ros.pointcloud import as_time
from dcgrasp_ros.requests import RequestError

__all__ = ['goal_to_request', 'goal_has_cloud', 'result_message', 'error_message', 'feedback',
           'METRIC_FIELDS', 'TIMING_FIELDS', 'STAGE_SPANS', 'overall_progress']

R = GenerateGrasps.Result
METRIC_FIELDS = {
    'max_penetration_m': 'max_penetration', 'in_contact': 'in_contact',
    'contact_ratio': 'contact_ratio', 'root_distance_m': 'root_distance',
    'root_distance_error_m': 'root_distance_error', 'angle_error_deg': 'angle_error_deg',
    'profile_error_m': 'profile_error', 'failed': 'failed', 'converged': 'converged',
    'init_max_penetration_m': 'init_max_penetration', 'init_profile_error_m': 'init_profile_error',
    'init_root_distance_error_m': 'init_root_distance_error',
    'init_angle_error_deg': 'init_angle_error_deg',
    'unobserved_contact_share': 'unobserved_contact_share', 'penetration_bound_m': 'penetration_bound',
    'penetration_uncertain': 'penetration_uncertain',
}
"""Per-grasp metric (core ``GraspQuality`` / JSON ``metrics`` key) -> its Grasp field; any
other metric goes to ``metric_names`` / ``metric_values``."""
TIMING_FIELDS = ('preprocess_s', 'sampling_s', 'refinement_s', 'metrics_s', 'robot_s', 'total_s',
                 'queue_wait_s', 'node_total_s')
STAGE_SPANS = {'queued': (0.0, 0.0), 'preprocess': (0.0, 0.05), 'sampling': (0.05, 0.45),
               'refinement': (0.45, 0.95), 'metrics': (0.95, 1.0)}
"""Share of the overall progress of each stage (start, end), about its share of the time."""


# --------------------------------------------------------------------------- goal

def goal_has_cloud(goal) -> bool:
    """The goal brings its own cloud (else: the latest on object_cloud)."""
    return int(goal.cloud.width) * int(goal.cloud.height) > 0 or len(goal.cloud.data) > 0


def _scene(goal) -> dict:
    """The goal's ``viewpoint`` / ``support_plane`` request fields; RequestError naming the
    field for an inconsistent combination."""
    from dcgrasp_ros.core.pipeline.config import SUPPORT_PLANE_AUTO
    G = GenerateGrasps.Goal
    vp = list(goal.viewpoint)
    if vp and len(vp) != 3:
        raise RequestError(f"field 'viewpoint': {len(vp)} values; accepted: empty (the node's "
                           'viewpoint parameters) or [x, y, z]')
    mode, plane = goal.support_plane_mode, list(goal.support_plane)
    if mode not in (G.SUPPORT_PLANE_NONE, G.SUPPORT_PLANE_AUTO, G.SUPPORT_PLANE_GIVEN):
        raise RequestError(f"field 'support_plane_mode': {mode[:40]!r}; accepted: '' (none), "
                           f"{G.SUPPORT_PLANE_AUTO!r} or {G.SUPPORT_PLANE_GIVEN!r}")
    if (mode == G.SUPPORT_PLANE_GIVEN) != bool(plane):
        raise RequestError("field 'support_plane': give [a, b, c, d] exactly when "
                           f"support_plane_mode is {G.SUPPORT_PLANE_GIVEN!r} (got mode "
                           f'{mode!r} and {len(plane)} values)')
    return {'viewpoint': np.asarray(vp, np.float64) if vp else None,
            'support_plane': (np.asarray(plane, np.float64) if plane else
                              SUPPORT_PLANE_AUTO if mode == G.SUPPORT_PLANE_AUTO else None)}


def goal_to_request(goal, default_num_samples: int):
    """The validated core ``GraspRequest`` of a goal; zero / empty / -1 fields mean "sampled"
    or "the parameter" as the .action documents. :class:`RequestError` (code
    ``invalid_request``) naming the field otherwise, the same checks as the JSON path."""
    from dcgrasp_ros.core.pipeline.config import GraspRequest
    d = (goal.direction.x, goal.direction.y, goal.direction.z)
    controls = {
        'direction': None if d == (0.0, 0.0, 0.0) else np.asarray(d, np.float64),
        'root_distance': None if goal.root_distance == 0.0 else float(goal.root_distance),
        'shape': None if len(goal.shape) == 0 else np.asarray(goal.shape, np.float64),
        'num_samples': int(goal.num_samples) or int(default_num_samples),
        'seed': None if goal.seed == -1 else int(goal.seed),
        'hand_side': goal.hand_side or 'right',
        **_scene(goal),
    }
    try:
        return GraspRequest(**controls)
    except ValueError as exc:
        m = re.match(r'GraspRequest\.(\w+)', str(exc))
        raise RequestError(f"field '{m.group(1) if m else '(goal)'}': {exc}") from None


# --------------------------------------------------------------------------- results

def header(frame_id: str = '', stamp=None) -> Header:
    return Header(frame_id=str(frame_id), stamp=as_time(stamp))


def error_message(code: str, message: str, hdr: Header | None = None):
    """A GenerateGrasps result with status 'error'."""
    return R(header=hdr or Header(), status=R.STATUS_ERROR, error_code=str(code),
             error=str(message))


def _pose(position, axis_angle) -> Pose:
    p = Pose()
    p.position.x, p.position.y, p.position.z = (float(c) for c in position)
    o = p.orientation
    o.x, o.y, o.z, o.w = axis_angle_to_quaternion(axis_angle)
    return p


def _joint_state(hdr: Header, names: list[str], positions) -> JointState:
    return JointState(header=hdr, name=list(names),
                      position=[float(x) for x in np.asarray(positions).reshape(-1)])


def _fill_metrics(g: Grasp, row: dict) -> None:
    names, values = [], []
    for key, value in row.items():
        name = METRIC_FIELDS.get(key)
        if name is None:
            if isinstance(value, (bool, np.bool_, int, float, np.integer, np.floating)):
                names.append(str(key))
                values.append(float(value))
            continue
        kind = type(getattr(g, name))
        setattr(g, name, bool(value) if kind is bool else
                (math.nan if value is None else float(value)))
    g.metric_names, g.metric_values = names, values


def _matrix_pose(T) -> Pose:
    """A Pose of a 4x4 rigid transform."""
    T = np.asarray(T, np.float64).reshape(1, 4, 4)
    p = Pose()
    p.position.x, p.position.y, p.position.z = T[0, :3, 3].tolist()
    o = p.orientation
    o.x, o.y, o.z, o.w = matrix_quaternions(T)[0].tolist()
    return p


def _fill_conventions(g: Grasp, conventions: dict | None, length, i: int) -> None:
    """The grasp's robot-convention wrist pose and hand length (when the result has them)."""
    if conventions is not None:
        g.wrist_pose_robot = _matrix_pose(conventions['wrist_pose_robot'][i])
    g.hand_length_m = math.nan if length is None else float(np.asarray(length)[i])


def _fill_robot(g: Grasp, robot, i: int) -> None:
    """The grasp's robot-hand fields from ``RobotGrasps`` (left empty without one)."""
    if robot is None:
        return
    g.robot_joint_names = [str(n) for n in robot.joint_names]
    g.robot_joint_positions = np.asarray(robot.joint_positions, np.float64)[i].tolist()
    g.robot_base_pose = _matrix_pose(np.asarray(robot.base_pose)[i])
    g.robot_fingertips = [Point(x=float(a), y=float(b), z=float(c))
                          for a, b, c in np.asarray(robot.fingertips, np.float64)[i]]
    row = dict(robot.metrics[i]) if i < len(robot.metrics or ()) else {}
    numeric = {k: float(v) for k, v in row.items()
               if isinstance(v, (bool, np.bool_, int, float, np.integer, np.floating))}
    g.robot_metric_names, g.robot_metric_values = list(numeric), list(numeric.values())


def _grasp(result, i: int, hdr: Header, names: list[str]) -> Grasp:
    """Grasp ``i`` of a GraspResult as a typed message."""
    g = Grasp(index=i, wrist_pose=_pose(result.root[i], result.pose[i, 0]),
              joint_state=_joint_state(hdr, names, result.joint_positions[i]),
              keypoints=[Point(x=float(a), y=float(b), z=float(c))
                         for a, b, c in np.asarray(result.keypoints[i], np.float64)],
              direction=Vector3(**dict(zip('xyz', (float(c) for c in result.direction[i])))),
              mano_translation=np.asarray(result.translation[i], np.float64).reshape(3),
              mano_pose=np.asarray(result.pose[i], np.float64).reshape(48),
              distance_profile=[float(x) for x in np.asarray(result.distance_profile[i]).ravel()],
              table_clearance=_clearance(result, i))
    _fill_metrics(g, result.metrics[i].as_dict() if hasattr(result.metrics[i], 'as_dict')
                  else dict(result.metrics[i]))
    if getattr(result, 'pre_grasp_root', None) is not None:
        g.pre_grasp_wrist_pose = _pose(result.pre_grasp_root[i], result.pre_grasp_pose[i, 0])
        g.pre_grasp_joint_state = _joint_state(hdr, names, result.pre_grasp_joint_positions[i])
        g.pre_grasp_clearance = float(result.pre_grasp_clearance_m[i])
        g.pre_grasp_clear = bool(result.pre_grasp_clear[i])
    return g


def _clearance(result, i: int) -> float:
    """Grasp ``i``'s table clearance, metres (NaN without a support plane)."""
    c = getattr(result, 'table_clearance', None)
    return math.nan if c is None else float(np.asarray(c)[i])


def _finite_list(values) -> list[float]:
    """A scene vector as floats, or [] when absent / NaN (the .action's "empty: none")."""
    if values is None:
        return []
    arr = np.asarray(values, np.float64).reshape(-1)
    return arr.tolist() if np.isfinite(arr).all() else []


def _vector(values) -> Vector3:
    x, y, z = (float(c) for c in values)
    return Vector3(x=x, y=y, z=z)


def result_message(result, hdr: Header, hand=None, num_cloud_points: int = 0,
                   node_timings: dict | None = None):
    """The status-'ok' GenerateGrasps result of a core GraspResult, in the cloud's frame
    (``hdr``); ``node_timings``: ``queue_wait_s`` / ``node_total_s``."""
    from dcgrasp_ros.core.common.constants import KEYPOINT_NAMES
    names = joint_position_names(result, hand)
    conventions = convention_arrays(result)
    length, robot = getattr(result, 'hand_length_m', None), getattr(result, 'robot', None)
    grasps = []
    for i in range(len(result.translation)):
        g = _grasp(result, i, hdr, names)
        _fill_conventions(g, conventions, length, i)
        _fill_robot(g, robot, i)
        grasps.append(g)
    sampled = dict(result.sampled_controls or {})
    timings = {**dict(result.timings or {}), **dict(node_timings or {})}
    msg = R(header=hdr, status=R.STATUS_OK, error_code='', error='',
            grasps=grasps, best_index=int(result.best_index), keypoint_names=list(KEYPOINT_NAMES),
            hand_id=str(getattr(hand, 'hand_id', '') or ''), generator=str(result.generator),
            hand_side=hand_side(result), robot_hand='' if robot is None else str(robot.hand),
            robot_fingertip_names=[] if robot is None else [str(n) for n in robot.fingertip_names],
            num_cloud_points=int(num_cloud_points),
            sampled_root_distance=float(sampled.get('root_distance', 0.0)),
            sampled_shape=[float(x) for x in sampled.get('shape', ())],
            shape=[float(x) for x in np.asarray(result.shape)[0]] if len(result.shape) else [],
            seed=int(result.seed), viewpoint=_finite_list(getattr(result, 'viewpoint', None)),
            support_plane=_finite_list(getattr(result, 'support_plane', None)),
            warnings=[str(w) for w in getattr(result, 'warnings', None) or ()])
    if 'direction' in sampled:
        msg.sampled_direction = _vector(sampled['direction'])
    for name in TIMING_FIELDS:
        setattr(msg, name, float(timings.get(name, 0.0)))
    return msg


# --------------------------------------------------------------------------- feedback

def overall_progress(stage: str, fraction: float) -> float:
    """The goal's overall progress in [0, 1] at ``fraction`` of ``stage``."""
    lo, hi = STAGE_SPANS.get(stage, (0.0, 0.0))
    return lo + (hi - lo) * min(1.0, max(0.0, float(fraction)))


def feedback(stage: str, fraction: float, elapsed_s: float):
    return GenerateGrasps.Feedback(stage=str(stage), progress=overall_progress(stage, fraction),
                                   elapsed_s=float(elapsed_s))
