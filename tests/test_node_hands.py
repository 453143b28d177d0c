"""Left hands and robot-hand outputs through GraspNode, in-process with real rclpy: own Context
and domain, bounded spin loops (tests/ros_harness.py).

A left request on the mirrored cloud is answered with the mirror image of the right answer on
every topic; a node with a robot hand publishes grasp/robot_joint_states, grasp/robot_marker and
grasp/robot_base_pose and a ``robot`` block per grasp, and refuses requests of the other hand
side by name (a right robot hand left requests; ``allegro_left`` serves left requests and goals
and refuses right ones); a node without one has no robot topics.
"""
import math
import os
import tempfile

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402

from geometry_msgs.msg import PoseStamped  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from dcgrasp_ros import conversions as conv  # noqa: E402
from dcgrasp_ros.core.pipeline import handedness  # noqa: E402
from ros_harness import RELIABLE, GraspTopics, RosSession, domain_id  # noqa: E402

DOMAIN_ID = domain_id(90)
SMALL = [Parameter('refinement.iterations', value=8), Parameter('ddim_steps', value=4),
         Parameter('num_samples', value=2), Parameter('max_cloud_points', value=1024)]
M = np.diag([-1.0, 1.0, 1.0])


def cloud(mirror=False, n=900, seed=0):
    """An ellipsoid off the mirror plane x = 0 (fewer points than max_cloud_points: used whole)."""
    v = np.random.default_rng(seed).normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    pts = np.array([0.25, -0.1, 0.05]) + v * [0.05, 0.03, 0.035]
    nrm = v / [0.05, 0.03, 0.035]
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    if mirror:
        pts, nrm = handedness.mirror_points(pts), handedness.mirror_points(nrm)
    return conv.arrays_to_pointcloud2(pts, nrm, frame_id='table', stamp={'sec': 9, 'nanosec': 1})


@pytest.fixture(scope='module')
def ros():
    os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='dcgrasp_hands_log_'))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    r = RosSession(DOMAIN_ID, 'hands_tester')
    yield r
    r.close()


def _robot_sinks(ros, ns):
    """Subscriptions of the tester to the three robot topics: {topic: received list}."""
    sinks = {}
    for kind, topic in ((JointState, 'robot_joint_states'), (Marker, 'robot_marker'),
                        (PoseStamped, 'robot_base_pose')):
        sinks[topic] = []
        ros.tester.create_subscription(kind, f'{ns}/grasp/{topic}', sinks[topic].append, RELIABLE)
    return sinks


def _node(ros, ns, extra=(), pipeline=None):
    """(node, topics) of a GraspNode in namespace ``ns`` with the small settings + ``extra``."""
    from dcgrasp_ros.node import GraspNode
    node = ros.add(GraspNode(context=ros.context, namespace=ns, pipeline=pipeline,
                             parameter_overrides=SMALL + list(extra)))
    topics = GraspTopics(ros, ns)
    return node, topics


@pytest.fixture(scope='module')
def plain(ros):
    """(node, topics): the real pipeline, no robot hand."""
    node, topics = _node(ros, '/hands')
    topics.wait_connected(node)
    return node, topics


def _serve(node, topics, msg, request):
    assert topics.ros.spin_until(node.idle, 60.0)
    topics.ros.spin_for(0.3)                      # late mesh topics of an earlier request
    topics.send_cloud(node, msg)
    topics.clear()
    res = topics.request(request, settle=0.2)
    assert res['status'] == 'ok', res
    assert topics.ros.spin_until(lambda: topics.markers and topics.joints and topics.poses, 10.0)
    return res, topics.joints[-1], topics.markers[-1], topics.poses[-1]


def _array(grasps, key):
    return np.asarray([g[key] for g in grasps], np.float64)


def test_a_left_request_is_answered_with_the_mirror_of_the_right_one(plain):
    node, topics = plain
    req = {'direction': [0.2, -0.3, -1.0], 'root_distance': 0.07, 'num_samples': 2, 'seed': 4}
    right, r_js, r_mk, r_ps = _serve(node, topics, cloud(), {'request_id': 'right', **req})
    left_req = {**req, 'request_id': 'left', 'hand_side': 'left',
                'direction': (M @ req['direction']).tolist()}
    left, l_js, l_mk, l_ps = _serve(node, topics, cloud(mirror=True), left_req)
    assert (right['hand_side'], left['hand_side']) == ('right', 'left')
    assert left['requested']['hand_side'] == 'left' and left['robot'] is None
    assert left['best_index'] == right['best_index'] and left['seed'] == right['seed'] == 4
    rg, lg = right['grasps'], left['grasps']
    for key in ('translation', 'root', 'direction', 'keypoints', 'keypoints_mediapipe'):
        np.testing.assert_allclose(_array(lg, key), _array(rg, key) @ M, atol=2e-6, err_msg=key)
    for key in ('pose', 'joint_positions'):
        np.testing.assert_allclose(_array(lg, key), handedness.mirror_axis_angle(_array(rg, key)),
                                   atol=2e-6, err_msg=key)
    np.testing.assert_allclose(_array(lg, 'keypoints_wrist'), _array(rg, 'keypoints_wrist') * [1, -1, 1],
                               atol=2e-6)
    for a, b in zip(lg, rg):
        assert a['metrics'] == pytest.approx(b['metrics'], abs=1e-6, nan_ok=True)
    # the topics: joint state flipped, wrist mirrored, the mesh mirrored with its winding flipped
    np.testing.assert_allclose(l_js.position, handedness.mirror_axis_angle(np.asarray(r_js.position)),
                               atol=2e-6)
    np.testing.assert_allclose([l_ps.pose.position.x, l_ps.pose.position.y, l_ps.pose.position.z],
                               M @ [r_ps.pose.position.x, r_ps.pose.position.y, r_ps.pose.position.z],
                               atol=2e-6)
    r_tri = np.array([[p.x, p.y, p.z] for p in r_mk.points]).reshape(-1, 3, 3)
    l_tri = np.array([[p.x, p.y, p.z] for p in l_mk.points]).reshape(-1, 3, 3)
    np.testing.assert_allclose(l_tri, (r_tri @ M)[:, [0, 2, 1]], atol=2e-6)


def test_a_node_without_a_robot_hand_has_no_robot_topics(plain):
    node, topics = plain
    assert node.settings.robot_hand == 'none' and node.out.robot_joint_pub is None
    for topic in ('robot_joint_states', 'robot_marker', 'robot_base_pose'):
        assert topics.ros.tester.count_publishers(f'/hands/grasp/{topic}') == 0


class RobotDouble:
    """The real pipeline's grasps with hand-made robot-hand grasps attached (the ROS side's
    contract ``core.robot.grasps.RobotGrasps``): 3 joints, a tetrahedron at each wrist."""

    def __init__(self, pipeline):
        self.inner, self.hand, self.config = pipeline, pipeline.hand, pipeline.config

    def generate(self, points, normals, request, progress=None):
        from dcgrasp_ros.core.robot.grasps import RobotGrasps
        res = self.inner.generate(points, normals, request, progress=progress)
        n = len(res.translation)
        base = np.tile(np.eye(4), (n, 1, 1))
        base[:, :3, :3] = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]  # +90 deg about y
        base[:, :3, 3] = res.root
        tet = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0], [0, 0, 0.02]])
        res.robot = RobotGrasps(
            hand='allegro_right', joint_names=('joint_0.0', 'joint_1.0', 'joint_2.0'),
            joint_positions=np.linspace(0.1, 0.6, 3 * n).reshape(n, 3), base_pose=base,
            vertices=res.root[:, None] + tet, faces=np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]),
            fingertip_names=('link_3.0_tip', 'link_15.0_tip'),
            fingertips=res.root[:, None] + [[0.05, 0.0, 0.0], [0.0, 0.05, 0.0]],
            metrics=[{'max_penetration_m': 0.001, 'fingertips_in_contact': 2, 'refined': True}] * n)
        return res


@pytest.fixture(scope='module')
def robot(ros, plain):
    node, topics = _node(ros, '/robot_hands', [Parameter('robot_hand', value='allegro_right')],
                         RobotDouble(plain[0].pipeline))
    sinks = _robot_sinks(ros, '/robot_hands')
    topics.wait_connected(node)
    assert ros.spin_until(lambda: node.out.robot_marker_pub.get_subscription_count() >= 1, 10.0)
    return node, topics, sinks


def test_robot_topics_and_the_json_robot_block(robot):
    node, topics, sinks = robot
    res, _, _, _ = _serve(node, topics, cloud(), {'request_id': 'robot-1', 'num_samples': 2,
                                                  'seed': 2, 'direction': [0.0, 0.0, -1.0]})
    assert topics.ros.spin_until(lambda: all(sinks.values()), 10.0), {k: len(v) for k, v in sinks.items()}
    b = res['best_index']
    assert res['robot']['hand'] == 'allegro_right'
    assert res['robot']['joint_names'] == ['joint_0.0', 'joint_1.0', 'joint_2.0']
    assert res['robot']['fingertip_names'] == ['link_3.0_tip', 'link_15.0_tip']
    block = res['grasps'][b]['robot']
    np.testing.assert_allclose(block['joint_positions'], np.linspace(0.1, 0.6, 6).reshape(2, 3)[b],
                               atol=1e-6)
    s = math.sqrt(0.5)
    np.testing.assert_allclose(block['base_pose']['orientation'], [0, s, 0, s], atol=1e-6)
    np.testing.assert_allclose(block['base_pose']['position'], res['grasps'][b]['root'], atol=1e-6)
    assert block['metrics']['fingertips_in_contact'] == 2

    js = sinks['robot_joint_states'][-1]
    assert list(js.name) == res['robot']['joint_names'] and js.header.frame_id == 'table'
    np.testing.assert_allclose(js.position, block['joint_positions'], atol=1e-6)
    ps = sinks['robot_base_pose'][-1]
    q = ps.pose.orientation
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], [0, s, 0, s], atol=1e-9)
    np.testing.assert_allclose([ps.pose.position.x, ps.pose.position.y, ps.pose.position.z],
                               res['grasps'][b]['root'], atol=1e-6)
    mk = sinks['robot_marker'][-1]
    assert mk.type == Marker.TRIANGLE_LIST and mk.ns == 'dcgrasp_robot' and len(mk.points) == 12
    assert mk.header.frame_id == 'table' and mk.header.stamp.sec == 9


def test_a_left_request_with_a_robot_hand_is_refused_by_name(robot):
    node, topics, sinks = robot
    assert topics.ros.spin_until(node.idle, 60.0)
    res = topics.request({'request_id': 'left-robot', 'hand_side': 'left', 'num_samples': 1},
                         timeout=10.0)
    assert (res['status'], res['error_code']) == ('error', 'invalid_request')
    assert "hand_side='left'" in res['error'] and "robot_hand='allegro_right'" in res['error']


# ------------------------------------------------------------------ the real robot stage

def _robot_node(ros, ns: str, robot_hand: str):
    """A node under ``ns`` whose own pipeline retargets to ``robot_hand`` (the core robot
    stage; the refinement-only path), with sinks on its robot topics."""
    node, topics = _node(ros, ns, [Parameter('robot_hand', value=robot_hand),
                                   Parameter('checkpoint', value='none')])
    sinks = _robot_sinks(ros, ns)
    topics.wait_connected(node)
    assert ros.spin_until(lambda: node.out.robot_marker_pub.get_subscription_count() >= 1, 10.0)
    return node, topics, sinks


@pytest.fixture(scope='module')
def real_robot(ros):
    """A node whose own pipeline retargets to the shipped Allegro hand (core robot stage)."""
    return _robot_node(ros, '/allegro', 'allegro_right')


def test_the_robot_stage_end_to_end_on_topics_json_and_action(real_robot):
    from rclpy.action import ActionClient
    from geometry_msgs.msg import Vector3
    GenerateGrasps = pytest.importorskip('dcgrasp_interfaces.action').GenerateGrasps
    node, topics, sinks = real_robot
    res, _, _, _ = _serve(node, topics, cloud(), {'request_id': 'allegro', 'num_samples': 2,
                                                  'seed': 3, 'direction': [0.0, 0.0, -1.0],
                                                  'root_distance': 0.07})
    assert topics.ros.spin_until(lambda: all(sinks.values()), 20.0), {k: len(v) for k, v in sinks.items()}
    robot, b = res['robot'], res['best_index']
    assert robot['hand'] == 'allegro_right' and len(robot['joint_names']) == 16
    assert len(robot['fingertip_names']) == 4 and robot['mesh_kind'] in ('collision', 'visual')
    block = res['grasps'][b]['robot']
    assert len(block['joint_positions']) == 16 and len(block['fingertips']) == 4
    assert {'max_penetration_m', 'fingertips_in_contact', 'fingertip_error_m'} <= set(block['metrics'])
    js, ps, mk = (sinks[t][-1] for t in ('robot_joint_states', 'robot_base_pose', 'robot_marker'))
    assert list(js.name) == robot['joint_names']
    np.testing.assert_allclose(js.position, block['joint_positions'], atol=1e-6)
    np.testing.assert_allclose([ps.pose.position.x, ps.pose.position.y, ps.pose.position.z],
                               block['base_pose']['position'], atol=1e-6)
    tri = np.array([[p.x, p.y, p.z] for p in mk.points])
    assert len(tri) % 3 == 0 and len(tri) > 300
    assert np.linalg.norm(tri.mean(0) - [0.25, -0.1, 0.05]) < 0.25       # near the object
    # the action: the same request as a goal gives the same robot grasps, typed
    client = ActionClient(topics.ros.tester, GenerateGrasps, '/allegro/generate_grasps')
    assert client.wait_for_server(timeout_sec=10.0)
    sent = client.send_goal_async(GenerateGrasps.Goal(
        direction=Vector3(x=0.0, y=0.0, z=-1.0), root_distance=0.07, num_samples=2, seed=3))
    assert topics.ros.spin_until(sent.done, 20.0)
    done = sent.result().get_result_async()
    assert topics.ros.spin_until(done.done, 120.0)
    out = done.result().result
    assert out.status == 'ok', out.error
    assert out.robot_hand == 'allegro_right' and list(out.robot_fingertip_names) == robot['fingertip_names']
    assert out.robot_s > 0.0 and out.total_s >= out.robot_s
    g = out.grasps[b]
    assert list(g.robot_joint_names) == robot['joint_names']
    np.testing.assert_allclose(g.robot_joint_positions, block['joint_positions'], atol=1e-6)
    np.testing.assert_allclose([[p.x, p.y, p.z] for p in g.robot_fingertips], block['fingertips'],
                               atol=1e-6)
    metrics = dict(zip(g.robot_metric_names, g.robot_metric_values))
    assert metrics['max_penetration_m'] == pytest.approx(block['metrics']['max_penetration_m'], abs=1e-6)
    client.destroy()


# ------------------------------------------------------------------ a left robot hand

@pytest.fixture(scope='module')
def left_robot(ros):
    """A node whose own pipeline retargets left grasps to the shipped left Allegro hand."""
    return _robot_node(ros, '/allegro_left', 'allegro_left')


def test_a_left_robot_hand_serves_left_requests_and_goals(left_robot):
    """A left JSON request and a left goal are served with allegro_left grasps (the same
    robot grasps both ways); a right request is refused by name."""
    from rclpy.action import ActionClient
    from geometry_msgs.msg import Vector3
    GenerateGrasps = pytest.importorskip('dcgrasp_interfaces.action').GenerateGrasps
    node, topics, sinks = left_robot
    res, _, _, _ = _serve(node, topics, cloud(mirror=True),
                          {'request_id': 'left-allegro', 'hand_side': 'left', 'num_samples': 2,
                           'seed': 3, 'direction': [0.0, 0.0, -1.0], 'root_distance': 0.07})
    assert res['hand_side'] == 'left' and res['robot']['hand'] == 'allegro_left'
    assert topics.ros.spin_until(lambda: all(sinks.values()), 20.0), {k: len(v) for k, v in sinks.items()}
    b = res['best_index']
    block = res['grasps'][b]['robot']
    assert len(block['joint_positions']) == 16 and block['metrics']['joint_limit_violation'] == 0.0
    js = sinks['robot_joint_states'][-1]
    np.testing.assert_allclose(js.position, block['joint_positions'], atol=1e-6)
    client = ActionClient(topics.ros.tester, GenerateGrasps, '/allegro_left/generate_grasps')
    assert client.wait_for_server(timeout_sec=10.0)
    sent = client.send_goal_async(GenerateGrasps.Goal(
        direction=Vector3(x=0.0, y=0.0, z=-1.0), root_distance=0.07, num_samples=2, seed=3,
        hand_side='left'))
    assert topics.ros.spin_until(sent.done, 20.0)
    done = sent.result().get_result_async()
    assert topics.ros.spin_until(done.done, 120.0)
    out = done.result().result
    assert out.status == 'ok', out.error
    assert out.robot_hand == 'allegro_left' and out.hand_side == 'left'
    np.testing.assert_allclose(out.grasps[b].robot_joint_positions, block['joint_positions'],
                               atol=1e-5)
    client.destroy()
    assert topics.ros.spin_until(node.idle, 60.0)
    refused = topics.request({'request_id': 'right-on-left', 'num_samples': 1}, timeout=10.0)
    assert (refused['status'], refused['error_code']) == ('error', 'invalid_request')
    assert "hand_side='right'" in refused['error'] and "robot_hand='allegro_left'" in refused['error']
    assert 'a left robot hand' in refused['error']
