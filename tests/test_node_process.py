"""The INSTALLED grasp_node (ament prefix + lib/dcgrasp_ros/grasp_node, what `ros2 run` runs)
as its own process, talked to over Fast DDS on localhost; then grasp_client against it; then
SIGINT: clean exit, no traceback."""
import json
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
ament_index_python = pytest.importorskip('ament_index_python')

from visualization_msgs.msg import Marker  # noqa: E402

from dcgrasp_ros import conversions as conv  # noqa: E402
from ros_harness import GraspTopics, RosSession, domain_id  # noqa: E402

pytestmark = pytest.mark.slow  # starts two node processes and the client: about a minute

DOMAIN_ID = domain_id(20)  # ROS_DOMAIN_ID when set, else unique per run
NS = '/proc_test'
SMALL_ARGS = ['-p', 'refinement.iterations:=8', '-p', 'ddim_steps:=4', '-p', 'num_samples:=2',
              '-p', 'max_cloud_points:=1024']


def installed_executable(name='grasp_node') -> Path:
    prefix = ament_index_python.get_package_prefix('dcgrasp_ros')
    path = Path(prefix) / 'lib' / 'dcgrasp_ros' / name
    if not path.is_file():
        pytest.skip(f'{path} missing: install the package (scripts/test.sh does)')
    return path


def ros_env(log_dir):
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_LOG_DIR=str(log_dir), RMW_IMPLEMENTATION='rmw_fastrtps_cpp',
               PYTHONUNBUFFERED='1')
    # the launcher's `#!/usr/bin/env python3` must find this interpreter (the venv's)
    env['PATH'] = str(Path(sys.executable).parent) + os.pathsep + env.get('PATH', '')
    return env


def sphere(n=1500, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.array([0.0, 0.2, 0.1]) + 0.04 * v, v


def _start(ns, log_dir, extra=()):
    err = open(log_dir / 'stderr.txt', 'w')
    proc = subprocess.Popen([str(installed_executable()), '--ros-args', '-r', f'__ns:={ns}']
                            + list(extra), env=ros_env(log_dir), stdout=subprocess.PIPE,
                            stderr=err, text=True)
    err.close()
    return proc


def _stop(proc):
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)


@pytest.fixture(scope='module')
def processes():
    """The node under test and, started at the same time to overlap the start-up, a second
    node for the SIGTERM test."""
    dirs = [Path(tempfile.mkdtemp(prefix='dcgrasp_proc_')) for _ in range(2)]
    main = _start(NS, dirs[0], SMALL_ARGS)
    term = _start('/term_test', dirs[1], ['-p', 'refinement.iterations:=2'])
    yield {'main': (main, dirs[0] / 'stderr.txt', dirs[0]),
           'term': (term, dirs[1] / 'stderr.txt', dirs[1])}
    _stop(main)
    _stop(term)


@pytest.fixture(scope='module')
def node_process(processes):
    return processes['main']


class Peer(GraspTopics):
    """The tester's side of the node process's namespace."""

    def __init__(self):
        super().__init__(RosSession(DOMAIN_ID, 'proc_tester'), NS)

    def close(self):
        self.ros.close()


def test_installed_node_over_dds_then_client_then_clean_sigint(node_process):
    proc, stderr_path, log_dir = node_process
    peer = Peer()
    try:
        connected = peer.ros.spin_until(lambda: proc.poll() is None and peer.connected(), 90.0)
        assert connected, f'node did not come up (rc={proc.poll()}): {stderr_path.read_text()[-3000:]}'
        # the node prints its readiness only after the pipeline is built; discovery may come first
        pts, nrm = sphere()
        cloud = conv.arrays_to_pointcloud2(pts, nrm, frame_id='table', stamp={'sec': 9, 'nanosec': 1})
        res = None
        for attempt in range(60):  # bounded: until the node has the cloud
            peer.cloud_pub.publish(cloud)
            peer.ros.spin_for(0.2)
            res = peer.request({'request_id': f'p{attempt}', 'direction': [1.0, 0.0, 0.0],
                                'root_distance': 0.06, 'seed': 1}, f'p{attempt}')
            if res['error_code'] != 'no_cloud':
                break
        assert res['status'] == 'ok', res
        assert res['frame_id'] == 'table' and res['stamp'] == {'sec': 9, 'nanosec': 1}
        assert len(res['grasps']) == 2  # num_samples from --ros-args -p
        assert peer.ros.spin_until(lambda: peer.joints and peer.markers, 10.0)
        js, mk = peer.joints[-1], peer.markers[-1]
        assert js.header.frame_id == 'table' and len(js.name) == len(js.position) > 0
        np.testing.assert_allclose(js.position,
                                   res['grasps'][res['best_index']]['joint_positions'], atol=1e-6)
        assert mk.type == Marker.TRIANGLE_LIST and mk.header.frame_id == 'table'
        assert len(mk.points) > 0 and len(mk.points) % 3 == 0

        # malformed inputs: each answered with an error, the node survives
        bad_cloud = conv.arrays_to_pointcloud2(np.full((100, 3), np.nan), frame_id='table')
        for rid, text in (('m1', '{"request_id": "m1", "direction": [0, 0, 0]}'),
                          ('', '{{{{'),
                          ('m3', '{"request_id": "m3", "shape": [1, 2]}'),
                          ('m4', '{"request_id": "m4", "extra": true}')):
            r = peer.request(text, rid, timeout=10.0)
            assert r['status'] == 'error', r
        peer.cloud_pub.publish(bad_cloud)
        peer.ros.spin_for(0.5)
        r = peer.request({'request_id': 'after-nan-cloud'}, 'after-nan-cloud', timeout=10.0)
        assert r['status'] == 'error' and r['error_code'] == 'bad_cloud'
        peer.cloud_pub.publish(cloud)
        peer.ros.spin_for(0.5)
        r = peer.request({'request_id': 'good-again', 'num_samples': 1, 'seed': 2,
                          'direction': [0, 0, 1.0], 'root_distance': 0.05}, 'good-again')
        assert r['status'] == 'ok', r
        assert proc.poll() is None
    finally:
        peer.close()

    # grasp_client (installed launcher) against the running node: writes its three files
    obj = log_dir / 'sphere.npy'
    np.save(obj, sphere(n=800, seed=4)[0].astype(np.float32))
    out = log_dir / 'client_out'
    client = subprocess.run(
        [str(installed_executable('grasp_client')), '--object', str(obj), '--frame', 'obj',
         '--direction', '0', '0', '-1', '--root-distance', '0.05', '--num', '1', '--seed', '3',
         '--timeout', '60', '--out-dir', str(out), '--ros-args', '-r', f'__ns:={NS}'],
        env=ros_env(log_dir), capture_output=True, text=True, timeout=120)
    assert client.returncode == 0, client.stdout + client.stderr
    result = json.loads((out / 'result.json').read_text())
    assert result['status'] == 'ok' and result['frame_id'] == 'obj'
    npz = np.load(out / 'grasp.npz', allow_pickle=False)
    from dcgrasp_ros.core.pipeline.grasp_pipeline import NPZ_KEYS
    assert set(NPZ_KEYS) <= set(npz.files)
    assert npz['hand_vertices'].shape[0] == 1 and npz['hand_faces'].shape[1] == 3
    best = result['grasps'][result['best_index']]
    np.testing.assert_allclose(npz['root'][0], best['root'], atol=1e-5)
    assert (out / 'grasp.png').stat().st_size > 1000
    assert result['hand_side'] == 'right' and str(npz['hand_side']) == 'right'

    # a left hand from the client: the npz is rebuilt with the left hand model
    left_out = log_dir / 'client_left'
    client = subprocess.run(
        [str(installed_executable('grasp_client')), '--object', str(obj), '--frame', 'obj',
         '--direction', '0', '0', '-1', '--root-distance', '0.05', '--num', '1', '--seed', '3',
         '--hand-side', 'left', '--no-render', '--timeout', '60', '--out-dir', str(left_out),
         '--ros-args', '-r', f'__ns:={NS}'],
        env=ros_env(log_dir), capture_output=True, text=True, timeout=120)
    assert client.returncode == 0, client.stdout + client.stderr
    left = json.loads((left_out / 'result.json').read_text())
    assert left['status'] == 'ok' and left['hand_side'] == 'left'
    npz = np.load(left_out / 'grasp.npz', allow_pickle=False)
    assert str(npz['hand_side']) == 'left'
    best = left['grasps'][left['best_index']]
    np.testing.assert_allclose(npz['keypoints'][0], best['keypoints'], atol=1e-5)
    tips = npz['hand_vertices'][0][npz['direction_vertex_ids']].mean(0)   # the rebuilt left mesh
    assert np.linalg.norm(tips - np.asarray(best['root'])) < 0.2

    # SIGINT: clean exit, no traceback
    proc.send_signal(signal.SIGINT)
    try:
        stdout, _ = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail('grasp_node did not exit within 20 s of SIGINT')
    stderr = stderr_path.read_text()
    assert proc.returncode == 0, (proc.returncode, stderr[-3000:])
    assert 'Traceback' not in stderr and 'Traceback' not in stdout, stderr[-3000:]


def test_sigterm_is_clean_too(processes):
    proc, stderr_path, log_dir = processes['term']
    deadline = time.monotonic() + 90
    for _ in range(900):  # bounded wait for "ready:" in the node's log file
        if proc.poll() is not None or time.monotonic() > deadline:
            break
        logs = ''.join(p.read_text(errors='replace') for p in log_dir.rglob('*.log'))
        if 'ready:' in logs:
            break
        time.sleep(0.1)
    assert proc.poll() is None, stderr_path.read_text()[-3000:]
    proc.send_signal(signal.SIGTERM)
    try:
        stdout, _ = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail('grasp_node did not exit within 20 s of SIGTERM')
    stderr = stderr_path.read_text()
    assert proc.returncode == 0, stderr[-3000:]
    assert 'Traceback' not in stderr + stdout, stderr[-3000:]
