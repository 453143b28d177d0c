"""The node's cloud handling (issue 12): a ~1M-point reliable cloud is received and used, its
copy on the second subscription is dropped, the subscription callback does not convert, and
a bad newer cloud is answered with ``bad_cloud`` (never the older cloud)."""
import os
import tempfile

import numpy as np
import pytest

pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402

from dcgrasp_ros import conversions as conv  # noqa: E402
from ros_harness import GraspTopics, RosSession, domain_id  # noqa: E402

SMALL = [Parameter('refinement.iterations', value=4), Parameter('ddim_steps', value=2),
         Parameter('num_samples', value=1), Parameter('max_cloud_points', value=512)]
REQUEST = {'num_samples': 1, 'seed': 0, 'direction': [0, 0, 1.0], 'root_distance': 0.05}


def sphere(n, radius=0.04, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return np.array([0.3, 0.0, 0.1]) + radius * v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.fixture(scope='module')
def grasp():
    os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='dcgrasp_ros_log_'))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    from dcgrasp_ros.node import GraspNode
    ros = RosSession(domain_id(160))
    node = ros.add(GraspNode(context=ros.context, namespace='/clouds', parameter_overrides=SMALL))
    h = GraspTopics(ros, '/clouds')
    h.wait_connected(node)
    yield node, h
    ros.close()


def test_million_point_reliable_cloud_is_received_once_and_used(grasp):
    node, h = grasp
    msg = conv.arrays_to_pointcloud2(sphere(1_000_000), frame_id='million',
                                     stamp={'sec': 7, 'nanosec': 1})
    before = node.clouds.seq
    state = h.send_cloud(node, msg)  # reliable publisher: matched by both subscriptions
    h.ros.spin_for(0.5)              # the second copy, if any, has arrived by now
    assert node.clouds.seq == before + 1, 'the copy on the other subscription was converted'
    assert node.clouds.latest is state and state.error is None and state.message is None
    assert state.num_received == 1_000_000 and len(state.points) == 1_000_000
    res = h.request({'request_id': 'million', **REQUEST}, timeout=60.0)
    assert res['status'] == 'ok', res
    assert res['frame_id'] == 'million' and res['stamp'] == {'sec': 7, 'nanosec': 1}
    assert res['timings']['cloud_age_s'] >= 0.0


def test_an_unstamped_copy_arriving_after_the_conversion_is_still_a_copy(grasp):
    """A reliable publisher's message reaches the best-effort subscription too; when that copy
    comes after the conversion dropped the message (a loaded machine), an unstamped cloud was
    taken for a new one, and a caller could read the copy before it was converted."""
    node, _ = grasp
    msg = conv.arrays_to_pointcloud2(sphere(500, seed=3), frame_id='late')     # stamp 0
    state = node.clouds.receive(msg, 'reliable')
    state.convert()
    assert state.message is None and msg.header.stamp.sec == 0
    assert node.clouds.receive(msg, 'best_effort') is None                   # the copy
    other = conv.arrays_to_pointcloud2(sphere(500, seed=4), frame_id='late')
    assert node.clouds.receive(other, 'best_effort') is not None             # new bytes: new cloud


def test_callback_only_stores_the_message(grasp):
    node, _ = grasp
    msg = conv.arrays_to_pointcloud2(sphere(2000), frame_id='direct')
    state = node.clouds.receive(msg, 'reliable')
    assert state.message is msg and state.points is None  # conversion is not in the callback
    assert state.converted.wait(10.0) and state.error is None and len(state.points) == 2000


@pytest.mark.parametrize('name, points, words', [
    ('10 m wide', sphere(500, radius=5.0), ['object size', '[0.01, 0.5] m']),
    ('2 mm wide', sphere(500, radius=0.001), ['object size', '[0.01, 0.5] m']),
    ('1e30 rows', np.vstack([sphere(246), np.full((10, 3), 1e30)]), ['10 of 256', 'beyond']),
])
def test_a_bad_newer_cloud_is_answered_with_bad_cloud(grasp, name, points, words):
    node, h = grasp
    h.send_cloud(node, conv.arrays_to_pointcloud2(sphere(1500), frame_id='good'))
    assert h.request({'request_id': f'good-{name}', **REQUEST})['status'] == 'ok'
    h.send_cloud(node, conv.arrays_to_pointcloud2(points, frame_id='bad', dtype=np.float64))
    res = h.request({'request_id': f'bad-{name}', **REQUEST}, timeout=30.0)
    assert res['status'] == 'error' and res['error_code'] == 'bad_cloud', res
    assert res['frame_id'] == 'bad'
    for word in words:
        assert word in res['error'], (word, res['error'])
