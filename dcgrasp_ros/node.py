"""The ``grasp_node`` executable: an rclpy node around :class:`GraspPipeline`.

Topics (all relative, so namespaces and remapping work):

- subscribes ``object_cloud`` (sensor_msgs/PointCloud2; QoS from ``qos.*``, default
  best-effort, which accepts reliable and best-effort publishers) and ``grasp_request``
  (std_msgs/String JSON, ``msg_schemas/grasp_request.schema.json``, reliable, KEEP_ALL);
- publishes ``grasp/result`` (std_msgs/String JSON, ``grasp_result.schema.json``; reliable,
  KEEP_ALL; exactly one per request: ok, or an error such as ``busy`` or ``shutting_down``),
  ``grasp/joint_states`` (JointState of the best grasp), ``grasp/marker`` (Marker
  TRIANGLE_LIST of the best hand), ``grasp/markers`` (MarkerArray of all samples, DELETEALL
  first) and ``grasp/wrist_pose`` (PoseStamped), all in the cloud's frame with the cloud's
  stamp; with a robot hand (parameter ``robot_hand`` not 'none') also
  ``grasp/robot_joint_states`` (URDF joint names), ``grasp/robot_base_pose`` and
  ``grasp/robot_marker`` of the best grasp's robot hand. Order per answered request: joint_states, wrist_pose, result, then the two mesh
  topics (built on their own thread; transient-local, like joint_states and wrist_pose);
- publishes ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, 1 Hz): model, device, queue
  depth, last latency, counts of ok, error and busy results.

Threads: the executor's request callback only queues the text (``request_backlog``); one
intake thread checks its size and nesting, parses and validates it and checks the cloud; one
worker thread computes grasps from a bounded queue (``queue_length``); a request that finds
either queue full gets an immediate ``busy`` error. Bad clouds and bad requests never stop the
node. On SIGINT or SIGTERM every request not yet answered (waiting or in flight) gets a
``shutting_down`` error, the results are flushed and the process exits 0.
"""
from __future__ import annotations

import dataclasses
import inspect
import os
import queue
import sys
import threading
import time
import traceback

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import String

from dcgrasp_ros import conversions as conv
from dcgrasp_ros.action_server import GraspActionServer
from dcgrasp_ros.clouds import CloudCache, CloudError, CloudState
from dcgrasp_ros.core.common.progress import Cancelled
from dcgrasp_ros.params import NodeSettings, ParameterGuard
from dcgrasp_ros.requests import request_id_of
from dcgrasp_ros.serving import (KEEP_ALL, SHUTTING_DOWN, SPIN_S, GraspPublishers, Job,
                                 QueueThread, Stats, StopSignals)

NODE_NAME = 'dcgrasp'
DIAGNOSTICS_PERIOD_S = 1.0
SHUTDOWN_JOIN_S = 0.5
"""How long shutdown waits for the worker to return from a computation it was asked to stop
(through its ``progress`` callback) and for the other threads, before abandoning them."""
ABANDON_JOIN_S = 0.05
"""How long shutdown waits for the worker when its pipeline has no stop hook."""


# ---------------------------------------------------------------------- the node

class GraspNode(Node):
    """Grasp synthesis node. ``pipeline`` is for tests only (a ready pipeline or a double);
    by default the node builds ``GraspPipeline(PipelineConfig(...))`` from its parameters,
    once, at start-up.

    Pieces: :class:`~dcgrasp_ros.params.ParameterGuard` (parameters), :class:`CloudCache`
    (``clouds``), two :class:`QueueThread` (``intake``: request texts to validated jobs;
    ``worker``: the jobs), :class:`GraspPublishers` (``out``: every output topic, the mesh
    thread) and :class:`Stats` (``stats``: the result counts on /diagnostics). Every request
    is answered exactly once (:meth:`Job.claim`), by whichever thread gets there first."""

    def __init__(self, node_name: str = NODE_NAME, *, pipeline=None, **kwargs):
        super().__init__(node_name, **kwargs)
        self._params = ParameterGuard(self, on_change=self._on_settings_changed)
        settings = self.settings
        self.pipeline = self._build_pipeline(settings) if pipeline is None else pipeline
        self.hand = getattr(self.pipeline, 'hand', None) or getattr(self.pipeline, 'hand_model', None)
        self.stats = Stats()
        self.stopping = threading.Event()
        """Set by :meth:`begin_shutdown`: no new work; every open request gets shutting_down."""
        self._current: Job | None = None
        self.threads_stopped: bool | None = None
        """After destroy_node: whether every request thread ended (None before)."""
        self.clouds = CloudCache(self.get_logger())
        self.out = GraspPublishers(self, self.hand, robot=settings.robot_hand != 'none')
        self.worker = QueueThread('dcgrasp-worker', self._process, self._worker_failed,
                                  maxsize=settings.queue_length)
        self.intake = QueueThread('dcgrasp-intake', self._intake, self._intake_failed,
                                  maxsize=settings.request_backlog)
        self.clouds.subscribe(self, settings.qos_reliability == 'reliable', settings.qos_depth)
        self.create_subscription(String, 'grasp_request', self.on_request, KEEP_ALL)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self.publish_diagnostics)
        self.actions = GraspActionServer(self)
        """The ``generate_grasps`` action (its goals run on ``worker`` too)."""
        self.get_logger().info(
            f'ready: listening on {self.resolve_topic_name("object_cloud")} '
            f'({settings.qos_reliability}) and {self.resolve_topic_name("grasp_request")}')

    def _build_pipeline(self, settings: NodeSettings):
        from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspPipeline
        t0 = time.monotonic()
        pipeline = GraspPipeline(settings.pipeline)
        self.get_logger().info(
            f'pipeline ready in {time.monotonic() - t0:.1f} s (generator: '
            f'{getattr(pipeline, "generator_name", "?")}, checkpoint: '
            f'{getattr(pipeline, "checkpoint_path", None) or "none"}, device: '
            f'{settings.pipeline.device})')
        return pipeline

    @property
    def settings(self) -> NodeSettings:
        return self._params.settings

    def _on_settings_changed(self, settings: NodeSettings) -> None:
        apply = getattr(self.pipeline, 'update_config', None)
        if callable(apply):
            apply(settings.pipeline)

    # ------------------------------------------------------------------ answers

    def _publish(self, result: dict) -> None:
        self.stats.record(result)
        self.out.result(result)

    def answer_error(self, request_id: str, message: str, code: str,
                     cloud: CloudState | None = None, job: Job | None = None) -> None:
        """One ``error`` result (in the cloud's frame when there is one); for a ``job``, only
        when nobody answered it yet."""
        if job is not None and not job.claim():
            return
        if code not in ('busy', 'shutting_down'):
            self.get_logger().warning(f'request {request_id!r}: {code}: {message}',
                                      throttle_duration_sec=1.0)
        self._publish(conv.error_result_dict(
            request_id, message, code,
            frame_id=cloud.frame_id if cloud else '', stamp=cloud.stamp if cloud else None))

    def _busy(self, request_id: str, what: str, size: int, cloud=None) -> None:
        self.answer_error(request_id, f'node busy: {size} request(s) already waiting ({what}); '
                          'retry after the pending results arrive', 'busy', cloud)

    # ------------------------------------------------------------------ requests

    def cloud_problem(self, cloud: CloudState | None, received: float) -> tuple[str, str] | None:
        """(message, code) when the latest cloud cannot serve a request, else None."""
        if cloud is None:
            topic = self.resolve_topic_name('object_cloud')
            return (f'no point cloud received yet on {topic}; publish the object cloud '
                    '(sensor_msgs/PointCloud2) before requesting', 'no_cloud')
        if cloud.error is not None:
            return (f'the latest cloud (frame {cloud.frame_id!r}, {cloud.num_received} points) '
                    f'is not usable: {cloud.error}; publish a valid object cloud', 'bad_cloud')
        age, max_age = received - cloud.received, self.settings.max_cloud_age_s
        if max_age > 0 and age > max_age:
            return (f'the latest cloud is stale: received {age:.1f} s ago, max_cloud_age_s is '
                    f'{max_age:g}; republish the cloud or raise max_cloud_age_s', 'stale_cloud')
        return None

    def request_problem(self, request) -> str | None:
        """Why this node cannot serve a valid request, or None: a hand side its robot hand does
        not serve (``core.pipeline.handedness.check_robot_hand``)."""
        from dcgrasp_ros.core.pipeline.handedness import check_robot_hand
        try:
            check_robot_hand(self.settings.robot_hand, getattr(request, 'hand_side', 'right'))
        except ValueError as exc:
            return f"field 'hand_side': {exc}"
        return None

    def on_request(self, msg: String) -> None:
        """Executor thread, O(1): hand the text to the intake thread (busy when its queue is
        full, shutting_down once stopping). Never raises."""
        try:
            text = msg.data
            if self.stopping.is_set():
                self.answer_error(request_id_of(text), *SHUTTING_DOWN)
                return
            try:
                self.intake.put((text, time.monotonic()))
            except queue.Full:
                self._busy(request_id_of(text), 'request_backlog', self.intake.queue.maxsize)
        except Exception:  # a callback must never stop the executor
            self.get_logger().error('request intake failed:\n' + traceback.format_exc())
            self.answer_error(request_id_of(getattr(msg, 'data', None)),
                              'internal error in the node while taking the request (see its '
                              'log)', 'pipeline_error')

    def _intake(self, item: tuple[str, float]) -> None:
        """Intake thread: validate, check the cloud, queue (or answer with an error now)."""
        text, received = item
        if self.stopping.is_set():
            self.answer_error(request_id_of(text), *SHUTTING_DOWN)
            return
        settings = self.settings
        try:
            rid, request = conv.parse_grasp_request(text, settings.num_samples,
                                                    settings.max_request_bytes)
        except conv.RequestError as exc:
            self.answer_error(exc.request_id, str(exc), exc.code)
            return
        problem = self.request_problem(request)
        if problem is not None:
            self.answer_error(rid, problem, 'invalid_request')
            return
        cloud = self.clouds.latest
        problem = self.cloud_problem(cloud, received)
        if problem is not None:
            self.answer_error(rid, *problem, cloud=cloud)
            return
        try:
            self.worker.put(Job(rid, request, cloud, received))
        except queue.Full:
            self._busy(rid, 'queue_length', self.worker.queue.maxsize, cloud)

    def _intake_failed(self, item: tuple[str, float]) -> None:
        self.get_logger().error('request validation failed:\n' + traceback.format_exc())
        self.answer_error(request_id_of(item[0]), 'internal error in the node while validating '
                          'the request (see its log)', 'pipeline_error')

    # ------------------------------------------------------------------ worker

    def _worker_failed(self, job: Job) -> None:
        self.get_logger().error('worker failed:\n' + traceback.format_exc())
        self.answer_error(job.request_id, 'internal error in the node (see its log)',
                          'pipeline_error', job.cloud, job)

    @staticmethod
    def _cooperative(generate) -> bool:
        """Whether ``generate`` takes a ``progress`` callback (``common.progress``)."""
        try:
            return 'progress' in inspect.signature(generate).parameters
        except (TypeError, ValueError):
            return False

    def _stop_check(self, stage: str, fraction: float) -> None:
        """The pipeline's progress callback on the JSON path: stops it once shutting down."""
        if self.stopping.is_set():
            raise Cancelled(f'shutting down during {stage}')

    def _call_pipeline(self, points, normals, request):
        """``pipeline.generate``, with a progress callback that raises ``Cancelled`` at
        shutdown when the pipeline takes one (so that shutdown ends the computation early)."""
        generate = self.pipeline.generate
        if self._cooperative(generate):
            return generate(points, normals, request, progress=self._stop_check)
        return generate(points, normals, request)

    def _generate(self, job: Job):
        """(result, cloud points, seconds spent preparing the cloud), or None after answering
        the request with an error."""
        try:
            started = time.monotonic()
            points, normals = self.clouds.prepared(job.cloud, self.settings.max_cloud_points,
                                                   self.get_logger())
            prepared_s = time.monotonic() - started
            return self._call_pipeline(points, normals, job.request), points, prepared_s
        except CloudError as exc:
            self.answer_error(job.request_id, str(exc), exc.code, job.cloud, job)
        except Cancelled:           # shutdown stopped it; shutdown answers the request
            self.answer_error(job.request_id, *SHUTTING_DOWN, job.cloud, job)
        except ValueError as exc:
            self.answer_error(job.request_id, f'the pipeline refused the request: {exc}',
                              'pipeline_error', job.cloud, job)
        except Exception as exc:
            if not self.stopping.is_set():
                self.get_logger().error(f'request {job.request_id!r}: pipeline failed:\n'
                                        + traceback.format_exc())
            self.answer_error(job.request_id, f'grasp generation failed ({type(exc).__name__}: '
                              f'{exc}); the node is still running, see its log for the traceback',
                              'pipeline_error', job.cloud, job)
        return None

    def _process(self, job: Job) -> None:
        """Worker thread: one request, from the prepared cloud to every published topic
        (nothing at all when shutdown answered it meanwhile)."""
        if self.stopping.is_set():
            self.answer_error(job.request_id, *SHUTTING_DOWN, job.cloud, job)
            return
        self._current = job
        try:
            job.request = self.with_viewpoint(job.request)
            if callable(getattr(job, 'run', None)):  # an action goal: it answers itself
                job.run()
                return
            started = time.monotonic()
            generated = self._generate(job)
            if generated is None or not job.claim():
                return  # answered already (an error, or shutting_down while computing)
            self._publish_grasps(job, *generated, started)
        finally:
            self._current = None

    def with_viewpoint(self, request):
        """``request`` with the ``viewpoint_mode`` parameters' viewpoint when it gives none
        (unchanged for mode 'none')."""
        vp = self.settings.default_viewpoint()
        if vp is None or not dataclasses.is_dataclass(request) or request.viewpoint is not None:
            return request
        return dataclasses.replace(request, viewpoint=vp)

    def _publish_grasps(self, job: Job, result, points, prepared_s: float, started: float):
        frame, stamp = job.cloud.frame_id, job.cloud.stamp
        self.out.grasps(result, frame, stamp)
        done = time.monotonic()
        out = conv.result_to_dict(
            result, request_id=job.request_id, frame_id=frame, stamp=stamp, hand=self.hand,
            request=job.request, num_cloud_points=len(points),
            extra_timings={'cloud_age_s': job.received - job.cloud.received,
                           'queue_wait_s': started - job.received,
                           'cloud_prep_s': prepared_s,
                           'node_total_s': done - job.received})
        self._publish(out)
        self.out.meshes(result, frame, stamp)
        self.get_logger().info(
            f'request {job.request_id!r}: {len(out["grasps"])} grasps, best #{out["best_index"]}, '
            f'{done - job.received:.2f} s')

    def idle(self) -> bool:
        """No request waiting or being computed (everything answered and published)."""
        return self.intake.idle() and self.worker.idle() and self.out.idle()

    # ------------------------------------------------------------------ diagnostics

    def diagnostics(self) -> DiagnosticStatus:
        """The node's /diagnostics status: model, device, queue depth, counts, last latency."""
        counts = self.stats.snapshot()
        waiting, busy_now = self.worker.waiting(), self._current is not None
        full = waiting >= self.worker.queue.maxsize
        latency = counts['last_latency_s']
        values = {
            'model': f'{getattr(self.pipeline, "generator_name", "?")} (checkpoint: '
                     f'{getattr(self.pipeline, "checkpoint_path", None) or "none"})',
            'device': str(self.settings.pipeline.device),
            'robot_hand': self.settings.robot_hand,
            'queue_depth': str(waiting), 'queue_length': str(self.worker.queue.maxsize),
            'intake_depth': str(self.intake.waiting()), 'in_flight': str(int(busy_now)),
            'last_latency_s': 'none' if latency is None else f'{latency:.3f}',
            'ok': str(counts['ok']), 'error': str(counts['error']), 'busy': str(counts['busy'])}
        return DiagnosticStatus(
            level=DiagnosticStatus.WARN if full or self.stopping.is_set() else DiagnosticStatus.OK,
            name=f'{self.get_fully_qualified_name()}: grasp synthesis',
            message=('shutting down' if self.stopping.is_set() else 'queue full' if full
                     else 'computing' if busy_now else 'idle'),
            hardware_id=values['device'],
            values=[KeyValue(key=k, value=v) for k, v in values.items()])

    def publish_diagnostics(self) -> None:
        try:
            msg = DiagnosticArray(status=[self.diagnostics()])
            msg.header.stamp = self.get_clock().now().to_msg()
            self.out.diagnostics_pub.publish(msg)
        except Exception:  # a timer callback must never stop the executor
            self.get_logger().error('diagnostics failed:\n' + traceback.format_exc(),
                                    throttle_duration_sec=10.0)

    # ------------------------------------------------------------------ shutdown

    def begin_shutdown(self) -> None:
        """Stop taking work and answer every open request with ``shutting_down`` now: the one
        being computed (its late result is never published), the validated ones waiting and
        the texts not yet validated. Idempotent; the executor may still spin afterwards."""
        self.stopping.set()
        self.actions.begin_shutdown()
        current = self._current
        if current is not None:
            self.answer_error(current.request_id, *SHUTTING_DOWN, current.cloud, current)
        self.intake.stop(SHUTDOWN_JOIN_S)  # validation is bounded: it ends at once
        for text, _ in self.intake.drain():
            self.answer_error(request_id_of(text), *SHUTTING_DOWN)
        for job in self.worker.drain():
            self.answer_error(job.request_id, *SHUTTING_DOWN, job.cloud, job)

    def shutdown(self) -> bool:
        """:meth:`begin_shutdown`, flush the results, stop the threads, destroy the node.
        False when a thread is still inside a computation (it holds no request any more)."""
        self.begin_shutdown()
        self.out.flush()
        self.destroy_node()
        return bool(self.threads_stopped)

    def _stop_threads(self) -> bool:
        """Stop the request threads; False when the worker is still inside a computation."""
        cooperative = self._current is not None and self._cooperative(self.pipeline.generate)
        stopped = self.intake.stop(SHUTDOWN_JOIN_S)
        stopped = self.worker.stop(SHUTDOWN_JOIN_S if cooperative else ABANDON_JOIN_S) and stopped
        return self.out.stop(SHUTDOWN_JOIN_S) and stopped

    def destroy_node(self) -> None:
        if not self.stopping.is_set() and rclpy.ok(context=self.context):
            self.begin_shutdown()
            self.out.flush()
        if self.threads_stopped is None:
            self.threads_stopped = self._stop_threads()
        self.clouds.stop(SHUTDOWN_JOIN_S)
        self.actions.shutdown()
        super().destroy_node()


def _version_requested(argv: list[str]) -> bool:
    own = argv[1:argv.index('--ros-args')] if '--ros-args' in argv else argv[1:]
    return '--version' in own


def _serve(stop: StopSignals) -> tuple[GraspNode | None, int]:
    """Build the node and spin it until a signal; (node, exit code)."""
    node = None
    try:
        node = GraspNode()
        stop.ready = True
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.event.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_S)
        return node, 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return node, 0
    except Exception as exc:
        if not rclpy.ok() or stop.event.is_set():
            return node, 0  # a signal arrived while the node was starting: not an error
        if isinstance(exc, (ValueError, OSError, ParameterException)):
            # start-up errors (bad parameters, missing checkpoint): say why, no traceback
            print(f'grasp_node: {type(exc).__name__}: {exc}', file=sys.stderr)
        else:
            traceback.print_exc()
        return node, 1


def main(args=None) -> int:
    """``grasp_node``. SIGINT/SIGTERM: every open request gets ``shutting_down``, exit 0
    within about a second. ``--version``: print the package and the interpreter, exit 0."""
    argv = list(sys.argv if args is None else args)
    if _version_requested(argv):
        print(f'grasp_node (dcgrasp_ros) python {sys.executable}')
        return 0
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopSignals()
    node, code = _serve(stop)
    stopped = True
    try:
        if node is not None:
            stopped = node.shutdown()
    finally:
        rclpy.try_shutdown()
        stop.restore()
    if stop.received is not None:
        node_log = f'{time.monotonic() - stop.received:.2f} s after the signal'
        print(f'grasp_node: stopped {node_log}', file=sys.stderr)
    if not stopped:
        # A computation without a stop hook is still running on the worker thread (it holds
        # no request: all were answered and flushed). Interpreter finalization would unwind
        # that thread through C++ frames (torch) and abort with "terminate called without an
        # active exception"; leave without finalizing instead.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


if __name__ == '__main__':
    sys.exit(main())
