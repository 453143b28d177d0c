"""GraspNode in-process with real rclpy: own Context and domain, an executor, bounded spin loops.

One node (real GraspPipeline built from small parameters) serves most tests; the no-cloud, the
busy-queue and the pipeline-failure tests use nodes in their own namespaces.
"""
import json
import math
import os
import tempfile
import threading

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402

from std_msgs.msg import String  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from dcgrasp_ros import conversions as conv  # noqa: E402
from ros_harness import GraspTopics as Harness, RosSession, domain_id  # noqa: E402

DOMAIN_ID = domain_id(150)  # ROS_DOMAIN_ID when set, else unique per run
SMALL = [Parameter('refinement.iterations', value=8),
         Parameter('ddim_steps', value=4),
         Parameter('num_samples', value=2),
         Parameter('max_cloud_points', value=1024)]


def sphere_cloud(n=1500, radius=0.04, centre=(0.3, -0.1, 0.05), seed=0):
    """Points and outward normals of a sphere (metres), off the origin of its frame."""
    v = np.random.default_rng(seed).normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.asarray(centre) + radius * v, v


@pytest.fixture(scope='module')
def ros():
    os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='dcgrasp_ros_log_'))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    r = RosSession(DOMAIN_ID)
    yield r
    r.close()


@pytest.fixture(scope='module')
def grasp(ros):
    """(node, harness) with the real pipeline, small settings, a sphere cloud published."""
    from dcgrasp_ros.node import GraspNode
    node = ros.add(GraspNode(context=ros.context, namespace='/main', parameter_overrides=SMALL))
    h = Harness(ros, '/main')
    h.wait_connected(node)
    return node, h


@pytest.fixture
def good_cloud(grasp):
    node, h = grasp
    pts, nrm = sphere_cloud()
    msg = conv.arrays_to_pointcloud2(pts, nrm, frame_id='object_frame',
                                     stamp={'sec': 42, 'nanosec': 7})
    assert h.ros.spin_until(node.idle, 60.0)
    h.ros.spin_for(0.3)  # late mesh topics of an earlier test
    h.send_cloud(node, msg)
    h.clear()
    return pts


# ------------------------------------------------------------------ success path, every topic

def test_good_request_publishes_every_topic_in_the_cloud_frame(grasp, good_cloud):
    node, h = grasp
    res = h.request({'request_id': 'ok-1', 'direction': [0.0, 0.0, -2.0],
                     'root_distance': 0.06, 'num_samples': 2, 'seed': 3}, settle=0.3)
    assert res['status'] == 'ok', res
    assert res['error'] is None and res['frame_id'] == 'object_frame'
    assert res['stamp'] == {'sec': 42, 'nanosec': 7}
    assert len(res['grasps']) == 2 and res['num_cloud_points'] == 1024
    assert res['requested']['direction'] == [0.0, 0.0, -1.0]  # normalised
    assert res['requested']['root_distance'] == 0.06
    for key in ('total_s', 'node_total_s', 'queue_wait_s'):
        assert res['timings'][key] >= 0.0
    best = res['grasps'][res['best_index']]
    assert len(best['keypoints']) == 21 and len(best['pose']) == 16
    np.testing.assert_allclose(np.linalg.norm(best['direction']), 1.0, atol=1e-4)
    # the grasp is in the cloud frame: the wrist is near the object, not near the origin
    assert np.linalg.norm(np.asarray(best['root']) - good_cloud.mean(0)) < 0.3

    # the meshes follow the result
    assert h.ros.spin_until(lambda: h.markers and h.arrays, 10.0)
    h.ros.spin_for(0.2)
    assert len(h.joints) == 1 and len(h.markers) == 1 and len(h.arrays) == 1 and len(h.poses) == 1
    js = h.joints[0]
    assert js.header.frame_id == 'object_frame' and js.header.stamp.sec == 42
    assert list(js.name) == res['joint_position_names']
    np.testing.assert_allclose(js.position, best['joint_positions'], atol=1e-6)

    mk = h.markers[0]
    faces = np.asarray(node.hand.faces)
    assert mk.type == Marker.TRIANGLE_LIST and mk.header.frame_id == 'object_frame'
    assert len(mk.points) == 3 * len(faces)
    tri = np.array([[p.x, p.y, p.z] for p in mk.points])
    assert np.linalg.norm(tri.mean(0) - good_cloud.mean(0)) < 0.3  # metres, near the object

    arr = h.arrays[0].markers
    assert arr[0].action == Marker.DELETEALL
    assert sorted(m.id for m in arr[1:]) == [0, 1]
    assert all(m.type == Marker.TRIANGLE_LIST and m.header.frame_id == 'object_frame'
               for m in arr[1:])

    ps = h.poses[0]
    assert ps.header.frame_id == 'object_frame'
    np.testing.assert_allclose([ps.pose.position.x, ps.pose.position.y, ps.pose.position.z],
                               best['root'], atol=1e-6)
    q = ps.pose.orientation
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], best['wrist_orientation'], atol=1e-6)


def test_absent_controls_are_sampled_and_reported(grasp, good_cloud):
    node, h = grasp
    res = h.request({'request_id': 'sampled', 'num_samples': 1, 'seed': 5})
    assert res['status'] == 'ok', res
    assert len(res['grasps']) == 1
    assert res['requested']['direction'] is None and res['requested']['root_distance'] is None
    assert res['sampled_controls'], 'sampled controls must be reported'


def test_best_effort_publisher_connects(grasp):
    node, h = grasp
    pts, nrm = sphere_cloud(seed=1)
    cloud = h.send_cloud(node, conv.arrays_to_pointcloud2(pts, nrm, frame_id='be_frame'),
                         best_effort=True)
    assert cloud.frame_id == 'be_frame' and cloud.error is None


# ------------------------------------------------------------------ bad requests

BAD_REQUESTS = [
    ('{"request_id": "j1", "direction": [0, 0', 'j1', 'invalid_json', 'JSON'),
    ('garbage', '', 'invalid_json', 'JSON'),
    ('{"direction": [0, 0, 1]}', '', 'invalid_request', 'request_id'),
    ('{"request_id": "u1", "speed": 3}', 'u1', 'invalid_request', 'speed'),
    ('{"request_id": "d0", "direction": [0, 0, 0]}', 'd0', 'invalid_request', 'direction'),
    ('{"request_id": "dn", "direction": [NaN, 1, 0]}', 'dn', 'invalid_request', 'direction'),
    ('{"request_id": "rn", "root_distance": -0.02}', 'rn', 'invalid_request', 'root_distance'),
    ('{"request_id": "ra", "root_distance": 12.0}', 'ra', 'invalid_request', 'root_distance'),
    ('{"request_id": "s9", "shape": [0, 0, 0, 0, 0, 0, 0, 0, 0]}', 's9', 'invalid_request', 'shape'),
    ('{"request_id": "sb", "shape": [0, 0, 0, 0, 0, 0, 0, 0, 0, 7]}', 'sb', 'invalid_request', 'shape'),
    ('{"request_id": "n0", "num_samples": 0}', 'n0', 'invalid_request', 'num_samples'),
    ('{"request_id": "nb", "num_samples": 100}', 'nb', 'invalid_request', 'num_samples'),
]


def test_every_bad_request_gets_one_error_naming_the_field(grasp, good_cloud):
    node, h = grasp
    for text, rid, code, field in BAD_REQUESTS:
        res = h.request(text, rid=rid, timeout=5.0)
        assert res['status'] == 'error' and res['error_code'] == code, (text, res)
        assert field in res['error'], (text, res['error'])
    h.ros.spin_for(0.3)
    assert len(h.results) == len(BAD_REQUESTS), 'exactly one result per request'
    assert not h.joints and not h.markers  # nothing else published for refused requests
    res = h.request({'request_id': 'after-bad', 'num_samples': 1, 'seed': 1,
                     'direction': [1.0, 0.0, 0.0], 'root_distance': 0.05})
    assert res['status'] == 'ok', res


def test_request_before_any_cloud(ros, grasp):
    from dcgrasp_ros.node import GraspNode
    node = ros.add(GraspNode(context=ros.context, namespace='/fresh', parameter_overrides=SMALL,
                             pipeline=grasp[0].pipeline))
    h = Harness(ros, '/fresh')
    h.wait_connected(node)
    res = h.request({'request_id': 'early'}, timeout=5.0)
    assert res['status'] == 'error' and res['error_code'] == 'no_cloud'
    assert 'object_cloud' in res['error']


def test_stale_cloud(grasp, good_cloud):
    node, h = grasp
    assert node.set_parameters([Parameter('max_cloud_age_s', value=0.2)])[0].successful
    try:
        h.ros.spin_for(0.4)
        res = h.request({'request_id': 'stale'}, timeout=5.0)
        assert res['status'] == 'error' and res['error_code'] == 'stale_cloud'
        assert 'max_cloud_age_s' in res['error']
    finally:
        node.set_parameters([Parameter('max_cloud_age_s', value=30.0)])


# ------------------------------------------------------------------ bad clouds

def _no_z_cloud():
    msg = conv.arrays_to_pointcloud2(sphere_cloud()[0])
    msg.fields = [f for f in msg.fields if f.name != 'z']
    return msg


def _truncated_cloud():
    msg = conv.arrays_to_pointcloud2(sphere_cloud()[0])
    msg.data = msg.data[:100]
    return msg


BAD_CLOUDS = {
    'empty': lambda: conv.arrays_to_pointcloud2(np.zeros((0, 3))),
    'all_nan': lambda: conv.arrays_to_pointcloud2(np.full((500, 3), np.nan)),
    'missing_z': _no_z_cloud,
    'truncated': _truncated_cloud,
    'single_point': lambda: conv.arrays_to_pointcloud2(np.ones((500, 3))),
    'collinear': lambda: conv.arrays_to_pointcloud2(
        np.linspace(0, 1, 300)[:, None] * np.array([[1.0, 2.0, 3.0]])),
    'too_few': lambda: conv.arrays_to_pointcloud2(sphere_cloud(n=5)[0]),
}


def test_bad_clouds_never_crash_and_the_next_request_says_why(grasp):
    node, h = grasp
    for name, make in BAD_CLOUDS.items():
        cloud = h.send_cloud(node, make())
        assert cloud.error, name
        res = h.request({'request_id': f'bad-{name}'}, timeout=5.0)
        assert res['status'] == 'error' and res['error_code'] == 'bad_cloud', (name, res)
        assert 'not usable' in res['error']
    # and a good cloud afterwards works again
    pts, nrm = sphere_cloud(seed=2)
    h.send_cloud(node, conv.arrays_to_pointcloud2(pts, nrm, frame_id='object_frame'))
    res = h.request({'request_id': 'good-again', 'num_samples': 1, 'seed': 0,
                     'direction': [0, 1.0, 0], 'root_distance': 0.05})
    assert res['status'] == 'ok', res


def test_huge_cloud_without_normals_is_downsampled_in_bounded_time(grasp):
    node, h = grasp
    pts, _ = sphere_cloud(n=300_000, seed=3)
    pts[::7] = np.nan  # and some NaN rows
    cloud = h.send_cloud(node, conv.arrays_to_pointcloud2(pts, frame_id='big'))
    assert cloud.error is None and cloud.normals is None
    res = h.request({'request_id': 'huge', 'num_samples': 1, 'seed': 0,
                     'direction': [0, 0, 1.0], 'root_distance': 0.05}, timeout=60.0)
    assert res['status'] == 'ok', res
    assert res['num_cloud_points'] == 1024 and res['frame_id'] == 'big'


# ------------------------------------------------------------------ pipeline failure, busy queue

class _Failing:
    def __init__(self, inner):
        self.inner = inner
        self.hand = inner.hand

    def generate(self, points, normals, request):
        raise RuntimeError('injected failure')


def test_pipeline_exception_becomes_error_result_and_node_carries_on(grasp, good_cloud):
    node, h = grasp
    real = node.pipeline
    node.pipeline = _Failing(real)
    try:
        res = h.request({'request_id': 'boom'}, timeout=10.0)
    finally:
        node.pipeline = real
    assert res['status'] == 'error' and res['error_code'] == 'pipeline_error'
    assert 'injected failure' in res['error']
    res = h.request({'request_id': 'after-boom', 'num_samples': 1, 'seed': 2,
                     'direction': [0, 0, 1.0], 'root_distance': 0.05})
    assert res['status'] == 'ok'


class BlockingPipeline:
    """Test double: blocks in generate until released, then delegates to the real pipeline."""

    def __init__(self, inner):
        self.inner = inner
        self.hand = inner.hand
        self.started = threading.Event()
        self.release = threading.Event()
        self.calls = 0

    def generate(self, points, normals, request):
        self.calls += 1
        self.started.set()
        if not self.release.wait(timeout=30.0):
            raise RuntimeError('BlockingPipeline was never released')
        return self.inner.generate(points, normals, request)


def test_busy_queue_answers_immediately_and_keeps_the_executor_responsive(ros, grasp):
    from dcgrasp_ros.node import GraspNode
    double = BlockingPipeline(grasp[0].pipeline)
    node = ros.add(GraspNode(context=ros.context, namespace='/busy', pipeline=double,
                             parameter_overrides=SMALL + [Parameter('queue_length', value=1)]))
    h = Harness(ros, '/busy')
    h.wait_connected(node)
    pts, nrm = sphere_cloud()
    h.send_cloud(node, conv.arrays_to_pointcloud2(pts, nrm, frame_id='object_frame'))
    req = {'num_samples': 1, 'seed': 0, 'direction': [0, 0, 1.0], 'root_distance': 0.05}
    h.req_pub.publish(String(data=json.dumps({'request_id': 'b1', **req})))
    assert ros.spin_until(double.started.is_set, 5.0)          # b1 is being computed
    h.req_pub.publish(String(data=json.dumps({'request_id': 'b2', **req})))  # b2 waits
    assert ros.spin_until(lambda: node.worker.waiting() == 1, 5.0)
    busy = h.request({'request_id': 'b3', **req}, timeout=5.0)  # b3: queue full
    assert busy['status'] == 'error' and busy['error_code'] == 'busy'
    assert 'queue_length' in busy['error']
    assert [r['request_id'] for r in h.results] == ['b3']
    # the executor is not blocked by the computation: clouds still arrive
    h.send_cloud(node, conv.arrays_to_pointcloud2(pts, nrm, frame_id='object_frame'))
    double.release.set()
    assert ros.spin_until(lambda: {'b1', 'b2'} <= {r['request_id'] for r in h.results}, 60.0)
    ros.spin_for(0.2)
    by_id = {}
    for r in h.results:
        by_id.setdefault(r['request_id'], []).append(r)
    assert {k: len(v) for k, v in by_id.items()} == {'b1': 1, 'b2': 1, 'b3': 1}
    assert by_id['b1'][0]['status'] == 'ok' and by_id['b2'][0]['status'] == 'ok'
    assert double.calls == 2
    assert by_id['b2'][0]['timings']['queue_wait_s'] > 0.0


def test_parameters_are_declared_with_descriptors_and_invalid_values_refused(grasp):
    node, _ = grasp
    desc = node.describe_parameter('refinement.iterations')
    assert desc.description and desc.type == Parameter.Type.INTEGER.value
    assert node.get_parameter('refinement.iterations').value == 8
    res = node.set_parameters([Parameter('num_samples', value=1000)])[0]
    assert not res.successful and 'num_samples' in res.reason
    res = node.set_parameters([Parameter('qos.reliability', value='reliable')])[0]
    assert not res.successful
    before = node.get_parameter('num_samples').value
    res = node.set_parameters_atomically([Parameter('num_samples', value=3),
                                          Parameter('refinement.iterations', value=-4)])
    assert not res.successful and 'iterations' in res.reason
    assert node.get_parameter('num_samples').value == before  # nothing half-applied
    assert node.settings.num_samples == before
    assert node.set_parameters([Parameter('num_samples', value=3)])[0].successful
    assert node.settings.num_samples == 3
    node.set_parameters([Parameter('num_samples', value=before)])
    assert math.isfinite(node.settings.max_cloud_age_s)


# ------------------------------------------------------------------ /diagnostics

def test_diagnostics_report_model_device_queue_latency_and_counts(ros, grasp, good_cloud):
    from diagnostic_msgs.msg import DiagnosticArray
    node, h = grasp
    name = f'{node.get_fully_qualified_name()}: grasp synthesis'
    seen = []
    sub = ros.tester.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: seen.extend({kv.key: kv.value for kv in s.values} for s in m.status
                              if s.name == name), 10)
    try:
        before = node.stats.snapshot()
        assert h.request({'request_id': 'diag-ok', 'num_samples': 1, 'seed': 4,
                          'direction': [0, 0, 1.0], 'root_distance': 0.05})['status'] == 'ok'
        assert h.request('{"request_id": "diag-bad", "num_samples": 0}', 'diag-bad',
                         timeout=5.0)['status'] == 'error'
        seen.clear()
        assert ros.spin_until(lambda: seen, 3.0), 'no /diagnostics status within 3 s (1 Hz)'
        values = seen[-1]
        assert values['device'] == 'cpu' and values['model'].startswith(node.pipeline.generator_name)
        assert values['robot_hand'] == 'none'
        assert values['queue_depth'] == '0' and values['queue_length'] == str(node.settings.queue_length)
        assert int(values['ok']) == before['ok'] + 1
        assert int(values['error']) == before['error'] + 1
        assert int(values['busy']) == before['busy']
        assert float(values['last_latency_s']) > 0.0
    finally:
        ros.tester.destroy_subscription(sub)
