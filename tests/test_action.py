"""The ``generate_grasps`` action across processes: the node (shipped model) in its own process,
an ActionClient here, over Fast DDS on localhost. Goal -> feedback -> typed ok result; a goal
canceled mid-run; a queued goal canceled without running; bad goals; SIGINT aborts an open goal
with shutting_down. The node runs with ROS_PYTHON_CHECK_FIELDS=1, so every field it fills is
type- and size-checked there."""
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.action import ActionClient  # noqa: E402

from action_msgs.msg import GoalStatus  # noqa: E402
from geometry_msgs.msg import Vector3  # noqa: E402

from dcgrasp_ros import conversions as conv  # noqa: E402
from dcgrasp_ros.core.common.constants import JOINT_NAMES, KEYPOINT_NAMES  # noqa: E402
from dcgrasp_ros.core.common.progress import STAGES  # noqa: E402
from ros_harness import GraspTopics, RosSession, domain_id  # noqa: E402

GenerateGrasps = pytest.importorskip('dcgrasp_interfaces.action').GenerateGrasps

pytestmark = pytest.mark.slow  # starts the node with the shipped model: about a minute

REPO = Path(__file__).resolve().parents[1]
DOMAIN_ID = domain_id(30)
NS = '/action_test'
RETREAT_M = 0.10  # the default pre_grasp_retreat_m
JOINT_POSITION_NAMES = [f'{j}_{a}' for j in JOINT_NAMES for a in 'xyz']
R = GenerateGrasps.Result


def sphere(n=2048, seed=0, centre=(0.0, 0.2, 0.1)):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.asarray(centre) + 0.04 * v, v


@pytest.fixture(scope='module')
def node():
    """The node process (working tree's package) and its stderr path."""
    log_dir = Path(tempfile.mkdtemp(prefix='dcgrasp_action_'))
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_LOG_DIR=str(log_dir), RMW_IMPLEMENTATION='rmw_fastrtps_cpp',
               PYTHONUNBUFFERED='1', ROS_PYTHON_CHECK_FIELDS='1',
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    with open(log_dir / 'stderr.txt', 'w') as err:
        proc = subprocess.Popen([sys.executable, '-m', 'dcgrasp_ros.node', '--ros-args', '-r',
                                 f'__ns:={NS}', '-p', 'max_cloud_age_s:=0.0', '-p', 'num_samples:=8'],
                                env=env, stdout=subprocess.DEVNULL, stderr=err)
    yield proc, log_dir / 'stderr.txt'
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)


class Client:
    """An ActionClient and the topic publishers of the node's namespace, in their own Context."""

    def __init__(self):
        self.ros = RosSession(DOMAIN_ID, 'action_tester')
        self.topics = GraspTopics(self.ros, NS)
        self.action = ActionClient(self.ros.tester, GenerateGrasps, f'{NS}/generate_grasps')

    def send(self, goal, timeout=20.0):
        """(goal handle, feedback list); the feedback list grows while the goal runs."""
        feedback = []
        fut = self.action.send_goal_async(goal, feedback_callback=lambda m: feedback.append(
            (time.monotonic(), m.feedback)))
        assert self.ros.spin_until(fut.done, timeout), 'goal not answered'
        handle = fut.result()
        assert handle.accepted
        return handle, feedback

    def result(self, handle, timeout=120.0):
        fut = handle.get_result_async()
        assert self.ros.spin_until(fut.done, timeout), 'no result'
        return fut.result()

    def run(self, goal, timeout=120.0):
        handle, feedback = self.send(goal)
        wrapped = self.result(handle, timeout)
        return wrapped.status, wrapped.result, feedback

    def close(self):
        self.action.destroy()
        self.ros.close()


@pytest.fixture(scope='module')
def client(node):
    proc, stderr = node
    c = Client()
    ready = c.ros.spin_until(lambda: proc.poll() is None and c.action.server_is_ready()
                             and c.topics.connected(), 120.0)
    assert ready, f'node not up (rc={proc.poll()}): {stderr.read_text()[-3000:]}'
    pts, nrm = sphere()
    cloud = conv.arrays_to_pointcloud2(pts, nrm, frame_id='table', stamp={'sec': 7, 'nanosec': 5})
    for _ in range(60):  # bounded: until the node has the cloud
        c.topics.cloud_pub.publish(cloud)
        c.ros.spin_for(0.2)
        status, res, _ = c.run(GenerateGrasps.Goal(num_samples=1, seed=0))
        if res.error_code != R.ERROR_NO_CLOUD:
            break
    assert res.status == 'ok', (res.error_code, res.error)
    yield c
    c.close()


def _unit(v):
    return np.array([v.x, v.y, v.z])


def _position(pose):
    return np.array([pose.position.x, pose.position.y, pose.position.z])


def test_goal_feedback_and_a_typed_ok_result(client):
    goal = GenerateGrasps.Goal(direction=Vector3(x=0.0, y=0.0, z=-2.0), num_samples=8, seed=42)
    status, res, feedback = client.run(goal)
    assert status == GoalStatus.STATUS_SUCCEEDED, (res.error_code, res.error)
    assert (res.status, res.error_code, res.error) == ('ok', '', '')
    assert res.header.frame_id == 'table' and (res.header.stamp.sec, res.header.stamp.nanosec) == (7, 5)
    assert len(res.grasps) == 8 and res.best_index < 8 and res.seed == 42
    assert res.generator == 'diffusion' and res.num_cloud_points == 2048
    assert list(res.keypoint_names) == list(KEYPOINT_NAMES) and res.hand_id
    # sampled controls: the direction was given, root distance and shape were drawn
    assert _unit(res.sampled_direction).tolist() == [0.0, 0.0, 0.0]
    assert 0.05 <= res.sampled_root_distance <= 0.11 and len(res.sampled_shape) == 10
    np.testing.assert_allclose(res.shape, res.sampled_shape, atol=1e-6)  # float32 grasps
    for name in ('preprocess_s', 'sampling_s', 'refinement_s', 'metrics_s', 'total_s', 'node_total_s'):
        assert getattr(res, name) > 0, name
    assert res.node_total_s >= res.total_s >= res.sampling_s
    for i, g in enumerate(res.grasps):
        assert g.index == i
        assert g.joint_state.name == JOINT_POSITION_NAMES and len(g.joint_state.position) == 48
        assert g.joint_state.header.frame_id == 'table'
        np.testing.assert_allclose(g.joint_state.position, g.mano_pose, atol=1e-6)
        assert len(g.keypoints) == 21 and len(g.mano_translation) == 3
        np.testing.assert_allclose(_position(g.wrist_pose),
                                   [g.keypoints[0].x, g.keypoints[0].y, g.keypoints[0].z], atol=1e-6)
        q = g.wrist_pose.orientation
        assert abs(math.hypot(q.x, q.y, q.z, q.w) - 1) < 1e-6
        d = _unit(g.direction)
        assert abs(np.linalg.norm(d) - 1) < 1e-5 and 0.02 < g.root_distance < 0.3
        assert g.angle_error_deg < 45.0                          # conditioned on (0, 0, -1)
        assert g.max_penetration >= 0 and 0 <= g.contact_ratio <= 1
        assert len(g.distance_profile) > 0 and math.isnan(g.table_clearance)
        assert len(g.metric_names) == len(g.metric_values)
        # pre-grasp: wrist retracted along -d by the parameter, same orientation, opened hand
        retreat = _position(g.wrist_pose) - _position(g.pre_grasp_wrist_pose)
        np.testing.assert_allclose(np.linalg.norm(retreat), RETREAT_M, atol=1e-4)
        np.testing.assert_allclose(retreat / RETREAT_M, d, atol=1e-3)
        assert g.pre_grasp_wrist_pose.orientation == g.wrist_pose.orientation
        assert g.pre_grasp_joint_state.name == JOINT_POSITION_NAMES
        fingers = np.abs(np.asarray(g.mano_pose)[3:]).sum()
        assert np.abs(np.asarray(g.pre_grasp_joint_state.position)[3:]).sum() < fingers
        assert g.pre_grasp_clear == (g.pre_grasp_clearance > 0)
    assert any(g.pre_grasp_clear for g in res.grasps)
    stages = [f.stage for _, f in feedback]
    assert set(stages) & set(STAGES), stages                      # at least one stage after acceptance
    assert all(0.0 <= f.progress <= 1.0 and f.elapsed_s >= 0 for _, f in feedback)
    progress = [f.progress for _, f in feedback if f.stage != 'queued']
    assert progress == sorted(progress)                           # monotone overall progress


def test_a_goal_with_its_own_cloud(client):
    pts, nrm = sphere(1500, seed=3, centre=(0.5, 0.0, 0.0))
    goal = GenerateGrasps.Goal(cloud=conv.arrays_to_pointcloud2(pts, nrm, frame_id='goal_frame',
                                                                stamp={'sec': 3, 'nanosec': 0}),
                               root_distance=0.07, num_samples=2, seed=5)
    status, res, _ = client.run(goal)
    assert status == GoalStatus.STATUS_SUCCEEDED, (res.error_code, res.error)
    assert res.header.frame_id == 'goal_frame' and res.num_cloud_points == 1500
    assert len(res.grasps) == 2 and res.sampled_root_distance == 0.0
    for g in res.grasps:  # in the goal cloud's frame: near its sphere at x = 0.5
        assert np.linalg.norm(_position(g.wrist_pose) - [0.5, 0.0, 0.0]) < 0.2


def test_a_goal_with_a_support_plane_and_a_viewpoint(client):
    """The goal's scene fields reach the pipeline and come back in the typed result."""
    rng = np.random.default_rng(4)
    pts, _ = sphere(1200, seed=4, centre=(0.0, 0.0, 0.045))
    pts = pts[pts[:, 2] > 0.0]                                    # a dome on the table z = 0
    table = np.c_[rng.uniform(-0.12, 0.12, (300, 2)), np.zeros(300)]
    table = table[np.linalg.norm(table[:, :2], axis=1) > 0.06]
    goal = GenerateGrasps.Goal(
        cloud=conv.arrays_to_pointcloud2(np.r_[pts, table], frame_id='cam'),
        direction=Vector3(x=1.0, y=0.0, z=-0.5), root_distance=0.08, num_samples=2, seed=1,
        viewpoint=[0.3, 0.0, 0.4], support_plane_mode=GenerateGrasps.Goal.SUPPORT_PLANE_GIVEN,
        support_plane=[0.0, 0.0, 2.0, 0.0])
    status, res, _ = client.run(goal, timeout=60.0)
    assert status == GoalStatus.STATUS_SUCCEEDED, (res.error_code, res.error)
    np.testing.assert_allclose(res.viewpoint, [0.3, 0.0, 0.4])
    np.testing.assert_allclose(res.support_plane, [0.0, 0.0, 1.0, 0.0])   # normalised
    clearance = [g.table_clearance for g in res.grasps]
    assert all(math.isfinite(c) for c in clearance) and clearance[res.best_index] >= -0.005
    assert not any(w.startswith('direction_through_support_plane') for w in res.warnings)
    # fingers pointing straight up: the hand can only come from below the table, and says so
    goal.direction, goal.num_samples = Vector3(x=0.0, y=0.0, z=1.0), 1
    status, res, _ = client.run(goal, timeout=60.0)
    assert status == GoalStatus.STATUS_SUCCEEDED, (res.error_code, res.error)
    assert any(w.startswith('direction_through_support_plane') for w in res.warnings), res.warnings


def test_a_left_goal_is_the_mirror_of_the_right_goal_on_the_mirrored_cloud(client):
    """hand_side 'left' on the cloud mirrored across x = 0 (and the direction mirrored): the
    typed result is the mirror image of the right one (MANO left pose, left wrist frame)."""
    pts, nrm = sphere(1500, seed=6, centre=(0.3, 0.05, 0.0))
    pts[:, 1] *= 0.7                                          # not symmetric about x = 0
    M = np.diag([-1.0, 1.0, 1.0])
    results = {}
    for side, sign in (('right', 1.0), ('left', -1.0)):
        goal = GenerateGrasps.Goal(
            cloud=conv.arrays_to_pointcloud2(pts * [sign, 1, 1], nrm * [sign, 1, 1], frame_id='cam'),
            direction=Vector3(x=sign * 0.3, y=0.1, z=-1.0), root_distance=0.07, num_samples=2,
            seed=9, hand_side=side)
        status, res, _ = client.run(goal, timeout=60.0)
        assert status == GoalStatus.STATUS_SUCCEEDED, (res.error_code, res.error)
        assert res.hand_side == side and res.robot_hand == ''
        results[side] = res
    right, left = results['right'], results['left']
    assert left.best_index == right.best_index
    flip = np.tile([1.0, -1.0, -1.0], 16)
    for r, g in zip(right.grasps, left.grasps):
        np.testing.assert_allclose(g.mano_pose, np.asarray(r.mano_pose) * flip, atol=1e-6)
        np.testing.assert_allclose(g.mano_translation, M @ np.asarray(r.mano_translation), atol=1e-6)
        np.testing.assert_allclose(_position(g.wrist_pose_robot), M @ _position(r.wrist_pose_robot),
                                   atol=1e-6)
        assert g.max_penetration == pytest.approx(r.max_penetration, abs=1e-9)
        assert g.hand_length_m == pytest.approx(r.hand_length_m) and g.hand_length_m > 0.1
        assert list(g.robot_joint_names) == [] and list(g.robot_fingertips) == []


def _wait_for_stage(client, feedback, stages, timeout=60.0):
    assert client.ros.spin_until(lambda: any(f.stage in stages for _, f in feedback), timeout), \
        [f.stage for _, f in feedback]


def test_cancel_mid_run_gets_the_canceled_result(client):
    handle, feedback = client.send(GenerateGrasps.Goal(num_samples=64, seed=1))
    _wait_for_stage(client, feedback, ('sampling', 'refinement'))
    stage = [f.stage for _, f in feedback][-1]
    t_cancel = time.monotonic()
    cancel = handle.cancel_goal_async()
    res_fut = handle.get_result_async()
    assert client.ros.spin_until(lambda: cancel.done() and res_fut.done(), 20.0)
    latency = time.monotonic() - t_cancel
    print(f'\n[action] cancel during {stage!r}: canceled result {latency * 1000:.0f} ms after '
          'the cancel request')
    assert len(cancel.result().goals_canceling) == 1
    wrapped = res_fut.result()
    assert wrapped.status == GoalStatus.STATUS_CANCELED
    assert (wrapped.result.status, wrapped.result.error_code) == ('error', R.ERROR_CANCELED)
    assert list(wrapped.result.grasps) == []
    # the node serves the next goal
    status, res, _ = client.run(GenerateGrasps.Goal(num_samples=1, seed=2))
    assert status == GoalStatus.STATUS_SUCCEEDED and len(res.grasps) == 1


def test_a_queued_goal_is_canceled_without_running(client):
    first, first_feedback = client.send(GenerateGrasps.Goal(num_samples=64, seed=3))
    _wait_for_stage(client, first_feedback, STAGES)
    second, second_feedback = client.send(GenerateGrasps.Goal(num_samples=1, seed=4))
    cancel = second.cancel_goal_async()
    second_res = second.get_result_async()
    first_res = first.get_result_async()
    assert client.ros.spin_until(second_res.done, 20.0)
    assert not first_res.done()                                  # the first is still computing
    wrapped = second_res.result()
    assert wrapped.status == GoalStatus.STATUS_CANCELED and cancel.done()
    assert wrapped.result.error_code == R.ERROR_CANCELED
    assert 'before it started' in wrapped.result.error
    assert not any(f.stage in STAGES for _, f in second_feedback)  # it never ran
    first.cancel_goal_async()
    assert client.ros.spin_until(first_res.done, 20.0)
    assert first_res.result().status == GoalStatus.STATUS_CANCELED


@pytest.mark.parametrize('goal, field', [
    (GenerateGrasps.Goal(root_distance=5.0), 'root_distance'),
    (GenerateGrasps.Goal(shape=[0.1, 0.2, 0.3]), 'shape'),
    (GenerateGrasps.Goal(num_samples=65), 'num_samples'),
    (GenerateGrasps.Goal(seed=-7), 'seed'),
    (GenerateGrasps.Goal(direction=Vector3(x=math.nan, y=0.0, z=1.0)), 'direction'),
    (GenerateGrasps.Goal(support_plane_mode='floor'), 'support_plane_mode'),
    (GenerateGrasps.Goal(support_plane_mode='given'), 'support_plane'),
    (GenerateGrasps.Goal(support_plane=[0.0, 0.0, 1.0, 0.0]), 'support_plane'),
    (GenerateGrasps.Goal(viewpoint=[0.0, 0.0]), 'viewpoint'),
    (GenerateGrasps.Goal(hand_side='up'), 'hand_side'),
], ids=['root_distance', 'shape', 'num_samples', 'seed', 'direction', 'support_plane_mode',
         'support_plane_without_mode', 'support_plane_values', 'viewpoint', 'hand_side'])
def test_a_bad_goal_is_aborted_naming_the_field(client, goal, field):
    status, res, _ = client.run(goal, timeout=20.0)
    assert status == GoalStatus.STATUS_ABORTED
    assert (res.status, res.error_code) == ('error', R.ERROR_INVALID_REQUEST), res.error
    assert f"field '{field}'" in res.error, res.error
    assert list(res.grasps) == []


def test_a_bad_goal_cloud_is_a_bad_cloud(client):
    nan_cloud = conv.arrays_to_pointcloud2(np.full((50, 3), np.nan), frame_id='cam')
    status, res, _ = client.run(GenerateGrasps.Goal(cloud=nan_cloud, num_samples=1), timeout=20.0)
    assert status == GoalStatus.STATUS_ABORTED
    assert res.error_code == R.ERROR_BAD_CLOUD and "goal's cloud" in res.error, res.error


def test_sigint_aborts_the_open_goal_with_shutting_down(node, client):
    """Last in the module: it stops the node."""
    proc, stderr = node
    handle, feedback = client.send(GenerateGrasps.Goal(num_samples=64, seed=9))
    res_fut = handle.get_result_async()
    _wait_for_stage(client, feedback, STAGES)
    proc.send_signal(signal.SIGINT)
    assert client.ros.spin_until(res_fut.done, 10.0), stderr.read_text()[-2000:]
    wrapped = res_fut.result()
    assert wrapped.status == GoalStatus.STATUS_ABORTED
    assert wrapped.result.error_code == R.ERROR_SHUTTING_DOWN
    assert proc.wait(timeout=10) == 0, stderr.read_text()[-2000:]
