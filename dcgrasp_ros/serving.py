"""The grasp node's machinery around the pipeline: request jobs answered exactly once, the
result counts, the queue threads, the output publishers and the signal handling of ``main``.

Used by :mod:`dcgrasp_ros.node` (:class:`~dcgrasp_ros.node.GraspNode`).
"""
from __future__ import annotations

import queue
import signal
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from dcgrasp_ros import conversions as conv

_STOP = object()
POLL_S = 0.2
"""How often the node's threads look at their stop flag."""
SPIN_S = 0.05
"""The executor loop of main() looks at the signal flag this often."""
FLUSH_S = 0.2
"""How long shutdown waits for the result subscribers to acknowledge the last results. The
results are already on the wire when published; a reader in another process acknowledges only
at the writer's next periodic heartbeat (about 2.5 s with Fast DDS here), so this is a short
grace for the transport, not a wait for every acknowledgement."""
SHUTTING_DOWN = ('the node is shutting down; resend the request to a running node',
                 'shutting_down')
"""(message, error_code) of the answer to every request still open at shutdown."""


@dataclass
class Job:
    request_id: str
    request: Any              # core GraspRequest (validated)
    cloud: Any                # dcgrasp_ros.node.CloudState the request is served from
    received: float           # time.monotonic() when the request arrived
    _answer: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def claim(self) -> bool:
        """True exactly once: the caller is the one that answers this request."""
        return self._answer.acquire(blocking=False)


@dataclass
class Stats:
    """Counts of the results published (for /diagnostics), thread-safe."""

    ok: int = 0
    error: int = 0
    busy: int = 0
    last_latency_s: float | None = None
    """node_total_s of the last ok result (request received to result published)."""
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def record(self, result: dict) -> None:
        with self._lock:
            if result.get('status') == 'ok':
                self.ok += 1
                self.last_latency_s = result.get('timings', {}).get('node_total_s')
            elif result.get('error_code') == 'busy':
                self.busy += 1
            else:
                self.error += 1

    def snapshot(self) -> dict:
        with self._lock:
            return {'ok': self.ok, 'error': self.error, 'busy': self.busy,
                    'last_latency_s': self.last_latency_s}


def qos_profile(reliable: bool, depth: int, latched: bool = False) -> QoSProfile:
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
                      history=HistoryPolicy.KEEP_LAST, depth=depth)


KEEP_ALL = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                      history=HistoryPolicy.KEEP_ALL)
"""QoS of grasp_request and grasp/result: reliable and KEEP_ALL, so a burst is never
overwritten in a history (every request is taken; every result stays until acknowledged)."""


# ---------------------------------------------------------------------- threads

class QueueThread:
    """A daemon thread that hands every queued item to ``handle``; ``on_error(item)`` runs when
    it raises (the thread never dies). ``latest_wins``: a full queue drops its oldest item."""

    def __init__(self, name: str, handle: Callable, on_error: Callable, maxsize: int,
                 latest_wins: bool = False):
        self.queue: queue.Queue = queue.Queue(maxsize=maxsize)
        self._handle, self._on_error, self._latest_wins = handle, on_error, latest_wins
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def put(self, item) -> None:
        """Queue an item; queue.Full when full (unless ``latest_wins``)."""
        if self._latest_wins:
            try:
                self.queue.get_nowait()
                self.queue.task_done()
            except queue.Empty:
                pass
        self.queue.put_nowait(item)

    def waiting(self) -> int:
        """Items queued and not yet taken by the thread."""
        return self.queue.qsize()

    def idle(self) -> bool:
        return self.queue.unfinished_tasks == 0

    def drain(self) -> list:
        """Take every waiting item off the queue (they will not be handled)."""
        items = []
        while True:
            try:
                item = self.queue.get_nowait()
                self.queue.task_done()
            except queue.Empty:
                return items
            if item is not _STOP:
                items.append(item)

    def stop(self, timeout: float = 2.0) -> bool:
        """Ask the thread to stop after its current item; True when it ended within
        ``timeout`` (False: it is still inside ``handle``, e.g. a computation)."""
        self._stop.set()
        try:
            self.queue.put_nowait(_STOP)
        except queue.Full:
            pass
        self._thread.join(timeout=timeout)
        return not self._thread.is_alive()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                item = self.queue.get(timeout=POLL_S)
            except queue.Empty:
                continue
            try:
                if item is _STOP:
                    break
                self._handle(item)
            except Exception:
                self._on_error(item)
            finally:
                self.queue.task_done()


# ---------------------------------------------------------------------- publishing

class GraspPublishers:
    """The node's output topics. The result, joint state and wrist pose are published by the
    caller's thread; the meshes (about 9k triangle corners per grasp) are built and published
    on their own thread, so that they delay neither the result nor the next request.

    ``robot``: a robot hand is configured, so ``grasp/robot_joint_states``,
    ``grasp/robot_base_pose`` (with the joint state) and ``grasp/robot_marker`` (with the
    meshes) are created too, transient-local like the others, and published for every result
    that carries robot-hand grasps (``GraspResult.robot``)."""

    def __init__(self, node: Node, hand, robot: bool = False):
        self._node, self._hand = node, hand
        latched = qos_profile(True, 1, latched=True)
        self.robot_joint_pub = self.robot_marker_pub = self.robot_base_pub = None
        if robot:
            self.robot_joint_pub = node.create_publisher(JointState, 'grasp/robot_joint_states',
                                                         latched)
            self.robot_marker_pub = node.create_publisher(Marker, 'grasp/robot_marker', latched)
            self.robot_base_pub = node.create_publisher(PoseStamped, 'grasp/robot_base_pose',
                                                        latched)
        self.result_pub = node.create_publisher(String, 'grasp/result', KEEP_ALL)
        self.joint_pub = node.create_publisher(JointState, 'grasp/joint_states', latched)
        self.marker_pub = node.create_publisher(Marker, 'grasp/marker', latched)
        self.markers_pub = node.create_publisher(MarkerArray, 'grasp/markers', latched)
        self.wrist_pub = node.create_publisher(PoseStamped, 'grasp/wrist_pose', latched)
        self.diagnostics_pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._meshes = QueueThread('dcgrasp-meshes', self._publish_meshes, self._mesh_failed,
                                   maxsize=1, latest_wins=True)

    def _alive(self) -> bool:
        return rclpy.ok(context=self._node.context)

    def result(self, result: dict) -> None:
        try:
            self.result_pub.publish(String(data=conv.dumps(result)))
        except Exception as exc:  # context shut down while answering
            if self._alive():
                self._node.get_logger().error(f'could not publish result: {exc}')

    def grasps(self, result, frame: str, stamp) -> None:
        """Joint state and wrist pose of the best grasp now; the meshes on the mesh thread."""
        self.joint_pub.publish(conv.result_to_joint_state(result, frame, stamp, self._hand))
        self.wrist_pub.publish(conv.result_to_wrist_pose(result, frame, stamp))
        if self._has_robot(result):
            self.robot_joint_pub.publish(conv.result_to_robot_joint_state(result, frame, stamp))
            self.robot_base_pub.publish(conv.result_to_robot_base_pose(result, frame, stamp))

    def _has_robot(self, result) -> bool:
        return self.robot_joint_pub is not None and getattr(result, 'robot', None) is not None

    def meshes(self, result, frame: str, stamp) -> None:
        self._meshes.put((result, frame, stamp))  # an older pending one is dropped

    def _publish_meshes(self, item) -> None:
        result, frame, stamp = item
        marker, markers = conv.result_to_markers(result, frame, stamp, self._hand)
        self.marker_pub.publish(marker)
        self.markers_pub.publish(markers)
        if self._has_robot(result):
            self.robot_marker_pub.publish(conv.result_to_robot_marker(result, frame, stamp))

    def _mesh_failed(self, item) -> None:
        if self._alive():
            self._node.get_logger().error('mesh markers failed:\n' + traceback.format_exc())

    def idle(self) -> bool:
        return self._meshes.idle()

    def flush(self, timeout: float = FLUSH_S) -> bool:
        """Wait until every result subscriber acknowledged every result (True) or ``timeout``."""
        try:
            return self.result_pub.wait_for_all_acked(Duration(seconds=timeout))
        except Exception:  # context already shut down
            return False

    def stop(self, timeout: float = 2.0) -> bool:
        """Stop the mesh thread; False when it is still building a mesh after ``timeout``."""
        return self._meshes.stop(timeout)


# ---------------------------------------------------------------------- signals

class StopSignals:
    """SIGINT and SIGTERM handlers for :func:`main`: a signal sets :attr:`event` (the
    executor loop looks at it every SPIN_S); before the node is ready it interrupts the
    start-up instead (KeyboardInterrupt). rclpy's own handlers are off (they would shut the
    context down before the shutting_down results are published)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.event = threading.Event()
        self.received: float | None = None
        """time.monotonic() of the first signal."""
        self.ready = False
        self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}

    def _handle(self, signum, frame) -> None:
        if self.received is None:
            self.received = time.monotonic()
        self.event.set()
        if not self.ready:
            raise KeyboardInterrupt

    def restore(self) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
