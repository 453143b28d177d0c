"""The typed interface package dcgrasp_interfaces (built by scripts/build_interfaces.sh).

Checks that the generated Grasp message and GenerateGrasps action have the fields and types the
node fills, that filled messages survive rclpy (CDR) serialization, and that the C type support
loads in a real ActionServer / ActionClient pair (goal, feedback, result, cancel) in one process.
"""
import math
import os
import tempfile
import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.action import ActionClient, ActionServer, CancelResponse, GoalResponse  # noqa: E402
from rclpy.callback_groups import ReentrantCallbackGroup  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from action_msgs.msg import GoalStatus  # noqa: E402
from geometry_msgs.msg import Point, Pose, Vector3  # noqa: E402
from sensor_msgs.msg import JointState, PointCloud2, PointField  # noqa: E402

from dcgrasp_ros.core.common.constants import JOINT_NAMES, KEYPOINT_NAMES  # noqa: E402
from ros_harness import STEP_S, RosSession  # noqa: E402

try:
    from dcgrasp_interfaces.action import GenerateGrasps
    from dcgrasp_interfaces.msg import Grasp
except ImportError as exc:  # a hard failure: setup_env.sh builds the package on every machine
    raise ImportError(f'dcgrasp_interfaces is not installed in this environment ({exc}); '
                      'build it with `bash scripts/build_interfaces.sh` and run with '
                      'AMENT_PREFIX_PATH=<venv>') from exc

DOMAIN_ID = 210 + os.getpid() % 22  # 210..231: away from test_node (150..209) and the process test

# What the node fills, by field: the rosidl type names of get_fields_and_field_types().
GRASP_FIELDS = {
    'index': 'uint32',
    'wrist_pose': 'geometry_msgs/Pose',
    'joint_state': 'sensor_msgs/JointState',
    'keypoints': 'sequence<geometry_msgs/Point>',
    'direction': 'geometry_msgs/Vector3',
    'root_distance': 'double',
    'pre_grasp_wrist_pose': 'geometry_msgs/Pose',
    'pre_grasp_joint_state': 'sensor_msgs/JointState',
    'pre_grasp_clearance': 'double',
    'pre_grasp_clear': 'boolean',
    'mano_translation': 'double[3]',
    'mano_pose': 'double[48]',
    'distance_profile': 'sequence<double>',
    'max_penetration': 'double',
    'in_contact': 'boolean',
    'contact_ratio': 'double',
    'root_distance_error': 'double',
    'angle_error_deg': 'double',
    'profile_error': 'double',
    'failed': 'boolean',
    'converged': 'boolean',
    'table_clearance': 'double',
    'unobserved_contact_share': 'double',
    'penetration_bound': 'double',
    'penetration_uncertain': 'boolean',
    'init_max_penetration': 'double',
    'init_profile_error': 'double',
    'init_root_distance_error': 'double',
    'init_angle_error_deg': 'double',
    'wrist_pose_robot': 'geometry_msgs/Pose',
    'hand_length_m': 'double',
    'robot_joint_names': 'sequence<string>',
    'robot_joint_positions': 'sequence<double>',
    'robot_base_pose': 'geometry_msgs/Pose',
    'robot_fingertips': 'sequence<geometry_msgs/Point>',
    'robot_metric_names': 'sequence<string>',
    'robot_metric_values': 'sequence<double>',
    'metric_names': 'sequence<string>',
    'metric_values': 'sequence<double>',
}
GOAL_FIELDS = {
    'cloud': 'sensor_msgs/PointCloud2',
    'direction': 'geometry_msgs/Vector3',
    'root_distance': 'double',
    'shape': 'sequence<double>',
    'num_samples': 'uint16',
    'seed': 'int64',
    'viewpoint': 'sequence<double>',
    'support_plane_mode': 'string',
    'support_plane': 'sequence<double>',
    'hand_side': 'string',
}
TIMING_FIELDS = ('preprocess_s', 'sampling_s', 'refinement_s', 'metrics_s', 'robot_s', 'total_s',
                 'queue_wait_s', 'node_total_s')
RESULT_FIELDS = {
    'header': 'std_msgs/Header',
    'status': 'string',
    'error_code': 'string',
    'error': 'string',
    'grasps': 'sequence<dcgrasp_interfaces/Grasp>',
    'best_index': 'uint32',
    'keypoint_names': 'sequence<string>',
    'hand_id': 'string',
    'hand_side': 'string',
    'robot_hand': 'string',
    'robot_fingertip_names': 'sequence<string>',
    'generator': 'string',
    'num_cloud_points': 'uint32',
    'sampled_direction': 'geometry_msgs/Vector3',
    'sampled_root_distance': 'double',
    'sampled_shape': 'sequence<double>',
    'shape': 'sequence<double>',
    'seed': 'int64',
    'viewpoint': 'sequence<double>',
    'support_plane': 'sequence<double>',
    'warnings': 'sequence<string>',
    **{name: 'double' for name in TIMING_FIELDS},
}
FEEDBACK_FIELDS = {'stage': 'string', 'progress': 'float', 'elapsed_s': 'double'}
# The JSON result's per-grasp metric keys (core METRIC_KEYS) and the Grasp field each maps to.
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
JOINT_POSITION_NAMES = [f'{j}_{a}' for j in JOINT_NAMES for a in 'xyz']  # 48


# ---------------------------------------------------------------------------------------------
# filled messages
def _cloud(n: int, rng: np.random.Generator) -> PointCloud2:
    """A dense x, y, z float32 cloud of n points on a 4 cm sphere (metres)."""
    v = rng.normal(size=(n, 3))
    pts = (0.04 * v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)  # (n, 3) m
    msg = PointCloud2()
    msg.header.frame_id = 'camera_color_optical_frame'
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1700000000, 250000000
    msg.height, msg.width = 1, n
    msg.fields = [PointField(name=c, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                  for i, c in enumerate('xyz')]
    msg.is_bigendian, msg.point_step, msg.row_step, msg.is_dense = False, 12, 12 * n, True
    msg.data = pts.tobytes()
    return msg


def _joint_state(positions: np.ndarray) -> JointState:
    js = JointState()
    js.header.frame_id = 'camera_color_optical_frame'
    js.name = list(JOINT_POSITION_NAMES)
    js.position = positions.astype(np.float64).tolist()
    return js


def _pose(position: np.ndarray, quat_xyzw: np.ndarray) -> Pose:
    p = Pose()
    p.position.x, p.position.y, p.position.z = (float(c) for c in position)
    (p.orientation.x, p.orientation.y, p.orientation.z,
     p.orientation.w) = (float(c) for c in quat_xyzw)
    return p


def _grasp(i: int, rng: np.random.Generator) -> Grasp:
    """A Grasp filled the way the node fills one, from pipeline-shaped arrays."""
    pose = rng.normal(scale=0.3, size=(16, 3))             # (16, 3) axis-angle, rad
    root = rng.normal(scale=0.05, size=3)                  # (3,) m
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)                                 # (3,) unit
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)                                 # (4,) x, y, z, w
    g = Grasp()
    g.index = i
    g.wrist_pose = _pose(root, q)
    g.joint_state = _joint_state(pose.reshape(48))
    g.keypoints = [Point(x=float(a), y=float(b), z=float(c))
                   for a, b, c in rng.normal(scale=0.06, size=(len(KEYPOINT_NAMES), 3))]
    g.direction = Vector3(x=float(d[0]), y=float(d[1]), z=float(d[2]))
    g.root_distance = 0.061
    g.pre_grasp_wrist_pose = _pose(root - 0.10 * d, q)    # retracted along -d by 0.10 m
    g.pre_grasp_joint_state = _joint_state(0.2 * pose.reshape(48))
    g.pre_grasp_clearance, g.pre_grasp_clear = 0.034, True
    g.mano_translation = rng.normal(scale=0.05, size=3)
    g.mano_pose = pose.reshape(48)
    g.distance_profile = rng.uniform(0.0, 0.02, size=32).tolist()
    g.max_penetration, g.in_contact, g.contact_ratio = 0.0021, True, 0.18
    g.root_distance_error, g.angle_error_deg, g.profile_error = 0.004, 3.5, 0.0031
    g.failed, g.converged, g.table_clearance = False, True, 0.012
    g.init_max_penetration, g.init_profile_error = 0.0113, 0.0064
    g.init_root_distance_error, g.init_angle_error_deg = 0.0011, 2.25
    g.wrist_pose_robot, g.hand_length_m = _pose(root, q[[1, 2, 3, 0]]), 0.187
    g.robot_joint_names = [f'joint_{k}.0' for k in range(16)]
    g.robot_joint_positions = rng.uniform(-0.2, 1.5, size=16).tolist()
    g.robot_base_pose = _pose(root + [0.0, 0.0, 0.01], q)
    g.robot_fingertips = [Point(x=float(a), y=float(b), z=float(c))
                          for a, b, c in rng.normal(scale=0.06, size=(4, 3))]
    g.robot_metric_names, g.robot_metric_values = ['max_penetration_m', 'refined'], [0.0018, 1.0]
    g.metric_names, g.metric_values = ['sim_displacement_cm'], [0.7]
    return g


def _goal(rng: np.random.Generator) -> GenerateGrasps.Goal:
    goal = GenerateGrasps.Goal()
    goal.cloud = _cloud(256, rng)
    goal.direction = Vector3(x=0.0, y=0.0, z=-1.0)
    goal.root_distance = 0.06
    goal.shape = [0.5] * 10
    goal.num_samples = 8
    goal.seed = 1234
    goal.viewpoint = [0.0, 0.0, 0.0]
    goal.support_plane_mode = GenerateGrasps.Goal.SUPPORT_PLANE_GIVEN
    goal.support_plane = [0.0, 0.0, 1.0, 0.02]
    goal.hand_side = 'right'
    return goal


def _result(n: int, rng: np.random.Generator) -> GenerateGrasps.Result:
    res = GenerateGrasps.Result()
    res.header.frame_id = 'camera_color_optical_frame'
    res.header.stamp.sec, res.header.stamp.nanosec = 1700000000, 250000000
    res.status, res.error_code, res.error = GenerateGrasps.Result.STATUS_OK, '', ''
    res.grasps = [_grasp(i, rng) for i in range(n)]
    res.best_index = n - 1
    res.keypoint_names = list(KEYPOINT_NAMES)
    res.hand_id, res.generator, res.num_cloud_points = 'mano_right_builtin', 'diffusion', 2048
    res.hand_side, res.robot_hand = 'left', 'allegro_right'
    res.robot_fingertip_names = ['link_15.0_tip', 'link_3.0_tip', 'link_7.0_tip', 'link_11.0_tip']
    res.sampled_direction = Vector3(x=0.0, y=0.6, z=-0.8)
    res.sampled_root_distance = 0.058
    res.sampled_shape = rng.normal(size=10).tolist()
    res.shape = list(res.sampled_shape)
    res.seed = 987654321012
    res.viewpoint, res.support_plane = [0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.02]
    for k, name in enumerate(TIMING_FIELDS):
        setattr(res, name, 0.01 * (k + 1))
    return res


# ---------------------------------------------------------------------------------------------
# types and serialization
@pytest.mark.parametrize('msg_type, expected', [
    (Grasp, GRASP_FIELDS), (GenerateGrasps.Goal, GOAL_FIELDS),
    (GenerateGrasps.Result, RESULT_FIELDS), (GenerateGrasps.Feedback, FEEDBACK_FIELDS)])
def test_fields_and_types(msg_type, expected):
    assert msg_type.get_fields_and_field_types() == expected


def test_every_json_metric_has_a_grasp_field():
    from dcgrasp_ros.core.pipeline.grasp_pipeline import METRIC_KEYS
    assert set(METRIC_FIELDS) == set(METRIC_KEYS)
    assert set(METRIC_FIELDS.values()) <= set(GRASP_FIELDS)


def test_goal_defaults_mean_sampled_or_parameter():
    goal = GenerateGrasps.Goal()
    assert goal.seed == -1                        # -1: a fresh random seed
    assert goal.num_samples == 0 and goal.root_distance == 0.0
    assert len(goal.cloud.data) == 0 and list(goal.shape) == [] and list(goal.viewpoint) == []
    assert (goal.direction.x, goal.direction.y, goal.direction.z) == (0.0, 0.0, 0.0)
    assert goal.support_plane_mode == GenerateGrasps.Goal.SUPPORT_PLANE_NONE == ''
    assert (GenerateGrasps.Goal.SUPPORT_PLANE_AUTO, GenerateGrasps.Goal.SUPPORT_PLANE_GIVEN) == \
        ('auto', 'given')
    assert goal.hand_side == ''


def test_result_constants_match_the_json_error_codes():
    import json
    from pathlib import Path
    schema = json.loads((Path(__file__).resolve().parents[1] / 'msg_schemas' /
                         'grasp_result.schema.json').read_text())
    json_codes = {c for c in schema['properties']['error_code']['enum'] if c}
    R = GenerateGrasps.Result
    msg_codes = {getattr(R, n) for n in dir(R) if n.startswith('ERROR_')}
    assert json_codes - {'invalid_json'} <= msg_codes          # no JSON to parse on the action
    assert msg_codes - json_codes == {'canceled'}
    assert (R.STATUS_OK, R.STATUS_ERROR) == ('ok', 'error')


@pytest.mark.parametrize('make', [
    lambda rng: _grasp(3, rng), _goal, lambda rng: _result(8, rng),
    lambda rng: GenerateGrasps.Feedback(stage=GenerateGrasps.Feedback.STAGE_REFINEMENT,
                                        progress=0.625, elapsed_s=0.41)],
    ids=['grasp', 'goal', 'result', 'feedback'])
def test_serialization_round_trip(make):
    msg = make(np.random.default_rng(7))
    data = serialize_message(msg)
    back = deserialize_message(data, type(msg))
    assert back == msg                            # (CDR padding bytes are not defined: no byte compare)
    assert back != type(msg)()                    # the filled message is not the default one


def test_serialization_keeps_the_values():
    """Decoded values are the encoded ones, to the bit."""
    rng = np.random.default_rng(11)
    res = _result(8, rng)
    back = deserialize_message(serialize_message(res), GenerateGrasps.Result)
    g, h = res.grasps[5], back.grasps[5]
    assert h.joint_state.name == JOINT_POSITION_NAMES and len(h.keypoints) == 21
    np.testing.assert_array_equal(np.asarray(h.joint_state.position), g.joint_state.position)
    np.testing.assert_array_equal(h.mano_pose, g.mano_pose)
    assert h.pre_grasp_wrist_pose == g.pre_grasp_wrist_pose and h.pre_grasp_clear
    np.testing.assert_array_equal(h.robot_joint_positions, g.robot_joint_positions)
    assert h.robot_joint_names == g.robot_joint_names and h.robot_fingertips == g.robot_fingertips
    assert (back.hand_side, back.robot_hand) == ('left', 'allegro_right')
    assert back.seed == 987654321012 and back.best_index == 7 and back.num_cloud_points == 2048
    assert abs(back.node_total_s - 0.01 * len(TIMING_FIELDS)) < 1e-15
    assert back.grasps[0].joint_state.header.frame_id == 'camera_color_optical_frame'
    res.grasps[0].table_clearance = math.nan      # NaN: no support plane
    assert math.isnan(deserialize_message(serialize_message(res),
                                          GenerateGrasps.Result).grasps[0].table_clearance)
    res.grasps[5].max_penetration += 1e-6
    again = deserialize_message(serialize_message(res), GenerateGrasps.Result)
    assert again.grasps[5].max_penetration == g.max_penetration != h.max_penetration


def test_wrong_types_are_refused_when_checked():
    """Jazzy checks field types only with check_fields=True (or ROS_PYTHON_CHECK_FIELDS=1)."""
    with pytest.raises(AssertionError):
        Grasp(check_fields=True, mano_pose=[0.0] * 47)           # fixed size 48
    with pytest.raises(AssertionError):
        GenerateGrasps.Goal(check_fields=True, num_samples=70000)  # uint16
    with pytest.raises(AssertionError):
        GenerateGrasps.Result(check_fields=True, status=3)
    Grasp(check_fields=True, mano_pose=[0.0] * 48, keypoints=[Point()] * 21)


# ---------------------------------------------------------------------------------------------
# a real action server and client in one process
class _Server:
    """Answers each goal: feedback until the client has seen some, then a result built from the
    goal. A goal with hand_side 'wait_for_cancel' gets feedback until its cancel is requested
    and then ends canceled with error_code 'canceled'."""

    def __init__(self, node, feedback_seen: threading.Event):
        self.feedback_seen = feedback_seen
        self.goals = []
        self.server = ActionServer(
            node, GenerateGrasps, 'generate_grasps', execute_callback=self.execute,
            goal_callback=lambda goal: GoalResponse.ACCEPT,
            cancel_callback=lambda handle: CancelResponse.ACCEPT,
            callback_group=ReentrantCallbackGroup())

    def execute(self, handle):
        goal = handle.request
        self.goals.append(goal)
        R = GenerateGrasps.Result
        deadline = time.monotonic() + 10.0
        stages = [GenerateGrasps.Feedback.STAGE_PREPROCESS, GenerateGrasps.Feedback.STAGE_SAMPLING,
                  GenerateGrasps.Feedback.STAGE_REFINEMENT, GenerateGrasps.Feedback.STAGE_METRICS]
        k = 0
        cancellable = goal.hand_side == 'wait_for_cancel'
        while time.monotonic() < deadline:
            if handle.is_cancel_requested:
                handle.canceled()
                return R(status=R.STATUS_ERROR, error_code=R.ERROR_CANCELED, error='goal canceled')
            if self.feedback_seen.is_set() and not cancellable:
                break
            handle.publish_feedback(GenerateGrasps.Feedback(
                stage=stages[k % len(stages)], progress=min(1.0, 0.25 * (k + 1)), elapsed_s=0.0))
            k += 1
            time.sleep(STEP_S)
        else:
            handle.abort()
            return R(status=R.STATUS_ERROR, error_code=R.ERROR_PIPELINE, error='test server timed out')
        res = _result(goal.num_samples, np.random.default_rng(goal.seed))
        res.header = goal.cloud.header
        res.num_cloud_points = goal.cloud.width * goal.cloud.height
        handle.succeed()
        return res


class _Ros(RosSession):
    """The shared harness with a server and a client node (three executor threads: the test
    server's execute callback waits for cancel requests)."""

    def __init__(self):
        os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='dcgrasp_ros_log_'))
        super().__init__(DOMAIN_ID, 'grasp_tester', threads=3)
        self.server_node = self.add(rclpy.create_node('grasp_server', namespace='/ifaces',
                                                      context=self.context))
        self.client_node = self.add(rclpy.create_node('grasp_client', namespace='/ifaces',
                                                      context=self.context))


@pytest.fixture(scope='module')
def action_pair():
    ros = _Ros()
    feedback_seen = threading.Event()
    server = _Server(ros.server_node, feedback_seen)
    client = ActionClient(ros.client_node, GenerateGrasps, 'generate_grasps')
    assert ros.spin_until(client.server_is_ready, 20.0), 'action server not discovered'
    yield ros, server, client, feedback_seen
    client.destroy()
    server.server.destroy()
    ros.close()


def _send(ros, client, goal, feedback: list, on_feedback=lambda: None):
    """Send a goal; its feedback is appended to ``feedback``. Returns the accepted goal handle."""
    def on_message(msg):
        feedback.append(msg.feedback)
        on_feedback()

    fut = client.send_goal_async(goal, feedback_callback=on_message)
    assert ros.spin_until(fut.done, 10.0), 'goal not answered'
    handle = fut.result()
    assert handle.accepted
    return handle


def test_action_goal_feedback_result(action_pair):
    ros, server, client, feedback_seen = action_pair
    feedback = []
    goal = _goal(np.random.default_rng(3))
    handle = _send(ros, client, goal, feedback, on_feedback=feedback_seen.set)
    res_fut = handle.get_result_async()
    assert ros.spin_until(res_fut.done, 15.0), 'no result'
    wrapped = res_fut.result()
    assert wrapped.status == GoalStatus.STATUS_SUCCEEDED
    res = wrapped.result
    assert res.status == 'ok' and len(res.grasps) == goal.num_samples == 8
    assert res.header.frame_id == 'camera_color_optical_frame' and res.num_cloud_points == 256
    assert res.grasps[2].joint_state.name == JOINT_POSITION_NAMES
    assert len(res.grasps[2].mano_pose) == 48 and len(res.grasps[2].keypoints) == 21
    stages = {GenerateGrasps.Feedback.STAGE_PREPROCESS, GenerateGrasps.Feedback.STAGE_SAMPLING,
              GenerateGrasps.Feedback.STAGE_REFINEMENT, GenerateGrasps.Feedback.STAGE_METRICS}
    assert feedback and all(f.stage in stages and 0.0 < f.progress <= 1.0 for f in feedback)
    # the server got the goal as sent, cloud bytes included
    got = server.goals[-1]
    assert bytes(got.cloud.data) == bytes(goal.cloud.data) and got.seed == 1234
    assert list(got.support_plane) == [0.0, 0.0, 1.0, 0.02] and got.support_plane_mode == 'given'


def test_action_cancel(action_pair):
    ros, server, client, _ = action_pair
    feedback = []
    goal = GenerateGrasps.Goal(num_samples=2, hand_side='wait_for_cancel')
    handle = _send(ros, client, goal, feedback)
    assert ros.spin_until(lambda: bool(feedback), 10.0), 'no feedback before cancel'
    cancel_fut = handle.cancel_goal_async()
    assert ros.spin_until(cancel_fut.done, 10.0), 'cancel not answered'
    assert len(cancel_fut.result().goals_canceling) == 1
    res_fut = handle.get_result_async()
    assert ros.spin_until(res_fut.done, 10.0), 'no result after cancel'
    wrapped = res_fut.result()
    assert wrapped.status == GoalStatus.STATUS_CANCELED
    assert wrapped.result.error_code == GenerateGrasps.Result.ERROR_CANCELED
    assert wrapped.result.grasps == []
