"""SIGTERM and SIGINT with a 64-sample request in flight and requests queued: every one of
them gets exactly one result (shutting_down, or ok when it finished first), the late result of
the interrupted computation is never published, and the node process exits 0 (no C++
terminate, no traceback). The time from the signal to the exit is printed, not asserted."""
import json
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from dcgrasp_ros import conversions as conv  # noqa: E402
from ros_harness import (GraspTopics, RosSession, count_by_id, domain_id, node_command,  # noqa: E402
                         node_env, wait_for_cloud)

pytestmark = pytest.mark.slow  # two node processes with the shipped model: about 20 s

QUEUED = 3
SIGNALS = {'sigterm': signal.SIGTERM, 'sigint': signal.SIGINT}


def sphere_cloud(n=1500, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return conv.arrays_to_pointcloud2(np.array([0.0, 0.2, 0.1]) + 0.04 * v, v, frame_id='obj')


@pytest.fixture(scope='module')
def processes():
    """One node per signal (default pipeline: the shipped diffusion model), started together."""
    procs = {}
    for name in SIGNALS:
        log_dir = Path(tempfile.mkdtemp(prefix=f'dcgrasp_{name}_'))
        err = open(log_dir / 'stderr.txt', 'w')
        procs[name] = (subprocess.Popen(node_command(f'/{name}_test', f'queue_length:={QUEUED}'),
                                        env=node_env(log_dir), stdout=subprocess.PIPE,
                                        stderr=err, text=True), log_dir / 'stderr.txt')
        err.close()
    yield procs
    for proc, _ in procs.values():
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


@pytest.mark.parametrize('name', list(SIGNALS))
def test_signal_answers_in_flight_and_queued_requests_then_exits_0(processes, name):
    proc, stderr_path = processes[name]
    ros = RosSession(domain_id(20), f'{name}_tester')
    peer = GraspTopics(ros, f'/{name}_test')
    try:
        wait_for_cloud(peer, sphere_cloud(), name)
        peer.clear()
        ids = ['inflight'] + [f'queued-{i}' for i in range(QUEUED)]
        status = []  # this node's /diagnostics values (1 Hz), newest last
        ros.tester.create_subscription(
            DiagnosticArray, '/diagnostics',
            lambda m: status.extend({kv.key: kv.value for kv in s.values} for s in m.status
                                    if s.name.startswith(f'/{name}_test/')), 10)
        peer.req_pub.publish(String(data=json.dumps(
            {'request_id': 'inflight', 'num_samples': 64, 'seed': 1})))
        # wait until the worker has taken the 64-sample request (about 3 s of compute) off the
        # queue, so the queue has room for all QUEUED requests even on a loaded machine
        assert ros.spin_until(lambda: status and status[-1]['in_flight'] == '1'
                              and status[-1]['queue_depth'] == '0', 20.0), status[-1:]
        for rid in ids[1:]:
            peer.req_pub.publish(String(data=json.dumps(
                {'request_id': rid, 'num_samples': 8, 'seed': 2})))
        ros.spin_for(0.3)
        assert not peer.results, peer.results  # nothing answered yet: all in flight or queued
        sent = time.monotonic()
        proc.send_signal(SIGNALS[name])
        exited = ros.spin_until(lambda: proc.poll() is not None, 20.0)
        exit_s = time.monotonic() - sent
        ros.spin_until(lambda: set(ids) <= set(count_by_id(peer.results)), 5.0)
        ros.spin_for(0.5)  # a late (second) result would arrive now
    finally:
        ros.close()
    if not exited:
        proc.kill()
    stdout, _ = proc.communicate(timeout=10)
    stderr = stderr_path.read_text()
    print(f'{name}: exit {proc.returncode} {exit_s:.2f} s after the signal; '
          f'{[(r["request_id"], r["error_code"] or "ok") for r in peer.results]}')
    assert exited, f'no exit within 20 s of {name}: {stderr[-2000:]}'
    assert proc.returncode == 0, (proc.returncode, stderr[-3000:])
    assert 'terminate called' not in stderr and 'Traceback' not in stderr + stdout, stderr[-3000:]
    assert count_by_id(peer.results) == {rid: 1 for rid in ids}, peer.results
    for r in peer.results:
        conv.validate_result(r)
        assert r['status'] == 'ok' or r['error_code'] == 'shutting_down', r
    assert any(r['error_code'] == 'shutting_down' for r in peer.results)
