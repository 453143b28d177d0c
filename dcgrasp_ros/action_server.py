"""The node's ``generate_grasps`` action server (dcgrasp_interfaces/action/GenerateGrasps).

A goal runs on the node's one worker thread, like a JSON request (never two pipeline calls at
once). Its life:

1. **accepted** (executor thread, quick): the goal is turned into the core ``GraspRequest``
   (``action_conversions.goal_to_request``: the same checks as the JSON path) and, without a
   cloud of its own, checked against the latest ``object_cloud``; then queued on the node's
   worker (``busy`` when the queue is full).
2. **run** (worker thread): the cloud is prepared, ``GraspPipeline.generate`` runs with a
   progress hook that publishes the feedback (``stage``, overall ``progress``, throttled) and
   raises ``common.progress.Cancelled`` as soon as a cancel (or shutdown) was requested, so a
   cancel ends the computation at its next DDIM step or refinement iteration.
3. **execute** (executor thread): once the outcome is known, whichever thread set it schedules
   ``goal_handle.execute`` on the executor; the execute callback sets the terminal state and
   returns the result at once. (No coroutine waits while the pipeline runs: Jazzy's executor
   resumes every pending coroutine on each cycle, i.e. it would busy-spin a core meanwhile.
   The goal therefore reports ACCEPTED, not EXECUTING, while it is computed; the feedback
   says what it is doing.)
4. Cancel (executor thread): always accepted. A goal still queued is answered at once and is
   never computed; a running one stops at its next progress call. Result ``canceled``.

Every error ends the goal aborted with ``status`` 'error', an ``error_code`` (the JSON codes:
``invalid_request``, ``no_cloud``, ``stale_cloud``, ``bad_cloud``, ``busy``,
``pipeline_error``, ``shutting_down``; ``canceled`` for a canceled goal) and a message naming
the problem. On shutdown (:meth:`GraspActionServer.begin_shutdown`, then :meth:`shutdown`)
every open goal is aborted with ``shutting_down`` and its result delivered before the node goes.
"""
from __future__ import annotations

import inspect
import queue
import threading
import time
import traceback

import rclpy
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup

from dcgrasp_interfaces.action import GenerateGrasps

from dcgrasp_ros import action_conversions as act
from dcgrasp_ros.clouds import CloudCache, CloudError, CloudState
from dcgrasp_ros.core.common.progress import Cancelled
from dcgrasp_ros.requests import RequestError

ACTION_NAME = 'generate_grasps'
FEEDBACK_PERIOD_S = 0.05
"""At most one feedback message per this many seconds within a stage (each stage's start is
always sent)."""
DELIVER_S = 0.5
"""How long :meth:`GraspActionServer.shutdown` spins to deliver the aborted goals' results."""
R = GenerateGrasps.Result
SHUTTING_DOWN = ('shutting_down', 'the node is shutting down; resend the goal to a running node')


class GoalJob:
    """One accepted goal: its request, its outcome (set once, by whichever thread is first)
    and the cancel flag the progress hook reads."""

    def __init__(self, handle, request, received: float, deliver):
        self.handle, self.request, self.received = handle, request, received
        self.request_id = f'goal:{bytes(handle.goal_id.uuid).hex()[:12]}'
        self.cloud = None                       # duck-typed for GraspNode.answer_error
        self.source = None                      # the CloudState of object_cloud it uses
        self.outcome = None                     # (terminal, result) once finished
        self._deliver = deliver                 # schedules the goal's execute callback
        self.cancel = threading.Event()
        self._lock = threading.Lock()
        self._state = 'queued'                  # -> 'running' -> 'done'
        self._last_feedback = (None, 0.0)
        self.run = None                         # set by the server: the worker calls it

    def claim(self) -> bool:
        """GraspNode.answer_error's hook: goals are never answered on the JSON topic."""
        return False

    def start(self) -> bool:
        """Queued -> running; False when the goal was finished (canceled, shut down) first."""
        with self._lock:
            if self._state != 'queued' or self.cancel.is_set():
                return False
            self._state = 'running'
            return True

    def finish(self, terminal: str, result) -> bool:
        """Set the outcome (``terminal``: 'succeed', 'abort' or 'canceled'); False when it
        was already set."""
        with self._lock:
            if self._state == 'done':
                return False
            self._state = 'done'
            self.outcome = (terminal, result)
        self._deliver(self)
        return True

    @property
    def queued(self) -> bool:
        return self._state == 'queued'

    def progress(self, stage: str, fraction: float) -> None:
        """The pipeline's progress hook (worker thread): feedback, and Cancelled on request."""
        if self.cancel.is_set():
            raise Cancelled(f'{self.request_id} canceled')
        now = time.monotonic()
        last_stage, last_t = self._last_feedback
        if stage == last_stage and now - last_t < FEEDBACK_PERIOD_S:
            return
        self._last_feedback = (stage, now)
        self.publish_feedback(stage, fraction)

    def publish_feedback(self, stage: str, fraction: float) -> None:
        try:
            self.handle.publish_feedback(act.feedback(stage, fraction,
                                                      time.monotonic() - self.received))
        except Exception:  # the goal or the context is going away: feedback is best effort
            pass


def _takes_progress(generate) -> bool:
    try:
        return 'progress' in inspect.signature(generate).parameters
    except (TypeError, ValueError):
        return False


class GraspActionServer:
    """``generate_grasps`` on ``node`` (a :class:`~dcgrasp_ros.node.GraspNode`): uses its
    ``settings``, ``pipeline``, ``hand``, ``clouds``, ``worker``, ``stats`` and
    ``cloud_problem``."""

    def __init__(self, node):
        self._node = node
        self._jobs: dict[bytes, GoalJob] = {}
        self._lock = threading.Lock()
        self._executor = None                   # the executor the goals are delivered on
        self.stopping = threading.Event()
        self.server = ActionServer(
            node, GenerateGrasps, ACTION_NAME, execute_callback=self._execute,
            goal_callback=lambda goal: GoalResponse.ACCEPT, cancel_callback=self._on_cancel,
            handle_accepted_callback=self._on_accepted, callback_group=ReentrantCallbackGroup())

    def open_goals(self) -> int:
        with self._lock:
            return len(self._jobs)

    # ------------------------------------------------------------------ executor thread

    def _on_accepted(self, handle) -> None:
        """Admit an accepted goal: queue it, or finish it with its error."""
        self._executor = self._node.executor or self._executor  # kept for shutdown
        received = time.monotonic()
        goal = handle.request
        try:
            if self.stopping.is_set():
                raise RequestError(SHUTTING_DOWN[1], code=SHUTTING_DOWN[0])
            request = act.goal_to_request(goal, self._node.settings.num_samples)
            problem = self._node.request_problem(request)
            if problem is not None:
                raise RequestError(problem)
            source = None
            if not act.goal_has_cloud(goal):
                source = self._node.clouds.latest
                problem = self._node.cloud_problem(source, received)
                if problem is not None:
                    raise RequestError(problem[0], code=problem[1])
        except RequestError as exc:
            request, error = None, act.error_message(exc.code, str(exc))
        job = GoalJob(handle, request, received, self._deliver)
        with self._lock:
            self._jobs[bytes(handle.goal_id.uuid)] = job
        if request is None:
            job.finish('abort', error)
            return
        job.source = source
        job.run = lambda: self._run(job)
        try:
            self._node.worker.put(job)
        except queue.Full:
            size = self._node.worker.queue.maxsize
            job.finish('abort', act.error_message(
                'busy', f'node busy: {size} request(s) already waiting (queue_length); resend '
                'the goal after the pending results arrive'))
            return
        job.publish_feedback('queued', 0.0)

    def _deliver(self, job: GoalJob) -> None:
        """Any thread: have the executor run the goal's execute callback (its result)."""
        executor = self._executor or self._node.executor
        if executor is not None:
            executor.create_task(job.handle.execute, self._execute)

    def _execute(self, handle):
        """Executor thread, once the outcome is known: terminal state and result."""
        with self._lock:
            job = self._jobs.pop(bytes(handle.goal_id.uuid), None)
        if job is None or job.outcome is None:  # not ours (cannot happen): end it cleanly
            handle.abort()
            return act.error_message(R.ERROR_PIPELINE, 'goal without an outcome')
        terminal, result = job.outcome
        self._end(handle, terminal, result)
        return result

    def _on_cancel(self, handle):
        """Accept every cancel; a queued goal is answered now (it never runs)."""
        with self._lock:
            job = self._jobs.get(bytes(handle.goal_id.uuid))
        if job is not None:
            job.cancel.set()
            if job.queued:
                job.finish('canceled', act.error_message(
                    R.ERROR_CANCELED, 'goal canceled before it started'))
        return CancelResponse.ACCEPT

    def _end(self, handle, terminal: str, result) -> None:
        """Terminal state of the goal (executor thread) and the node's result counts."""
        try:
            if terminal == 'succeed':
                handle.succeed()
            elif terminal == 'canceled' and handle.is_cancel_requested:
                handle.canceled()
            else:
                handle.abort()
        except Exception as exc:  # e.g. an invalid transition: the server aborts it after us
            self._node.get_logger().warning(f'goal state not set ({terminal}): {exc}')
        self._node.stats.record({'status': result.status, 'error_code': result.error_code,
                                 'timings': {'node_total_s': result.node_total_s}})

    # ------------------------------------------------------------------ worker thread

    def _cloud(self, job: GoalJob):
        """(points, normals, header) of the goal's cloud, or of the latest on object_cloud."""
        log, state = self._node.get_logger(), job.source
        if state is None:  # the goal's own cloud: converted here, off the executor
            msg = job.handle.request.cloud
            state = CloudState(seq=0, frame_id=msg.header.frame_id, stamp=msg.header.stamp,
                               received=job.received, source='goal', message=msg,
                               num_received=int(msg.width) * int(msg.height))
        try:
            points, normals = CloudCache.prepared(state, self._node.settings.max_cloud_points, log)
        except CloudError as exc:
            text = str(exc) if job.source else str(exc).replace('the latest cloud', "the goal's cloud")
            raise RequestError(text, code=exc.code) from None
        return points, normals, act.header(state.frame_id, state.stamp)

    def _run(self, job: GoalJob) -> None:
        """Worker thread: one goal, from its cloud to its outcome (never raises)."""
        if not job.start():
            return
        hdr = act.header()
        try:
            points, normals, hdr = self._cloud(job)
            started = time.monotonic()
            generate = self._node.pipeline.generate
            kwargs = {'progress': job.progress} if _takes_progress(generate) else {}
            result = generate(points, normals, job.request, **kwargs)
            msg = act.result_message(result, hdr, self._node.hand, len(points), {
                'queue_wait_s': started - job.received,
                'node_total_s': time.monotonic() - job.received})
            job.finish('succeed', msg)
        except Cancelled:
            job.finish('canceled', act.error_message(R.ERROR_CANCELED, 'goal canceled', hdr))
        except RequestError as exc:
            job.finish('abort', act.error_message(exc.code, str(exc), hdr))
        except ValueError as exc:
            job.finish('abort', act.error_message(
                R.ERROR_PIPELINE, f'the pipeline refused the goal: {exc}', hdr))
        except Exception as exc:
            self._node.get_logger().error(f'{job.request_id}: pipeline failed:\n'
                                          + traceback.format_exc())
            job.finish('abort', act.error_message(
                R.ERROR_PIPELINE, f'grasp generation failed ({type(exc).__name__}: {exc}); '
                'the node is still running, see its log', hdr))

    # ------------------------------------------------------------------ shutdown

    def begin_shutdown(self) -> None:
        """No new goals; every open goal ends aborted with ``shutting_down`` (a running one
        stops at its next progress call). Does not block; the executor may still spin."""
        self.stopping.set()
        with self._lock:
            jobs = list(self._jobs.values())
        for job in jobs:
            job.cancel.set()
            job.finish('abort', act.error_message(*SHUTTING_DOWN))

    def shutdown(self, timeout: float = DELIVER_S) -> None:
        """:meth:`begin_shutdown`, then spin the goals' executor (bounded) until their results
        are delivered, and destroy the action server. Call before the node is destroyed."""
        self.begin_shutdown()
        executor, context = self._executor, self._node.context
        deadline = time.monotonic() + timeout
        if executor is not None and self.open_goals():
            try:
                while time.monotonic() < deadline and rclpy.ok(context=context):
                    executor.spin_once(timeout_sec=0.02)
                    if not self.open_goals():
                        for _ in range(5):  # the get_result responses go out
                            executor.spin_once(timeout_sec=0.01)
                        break
            except Exception as exc:  # spinning elsewhere / shut down: nothing more to deliver
                self._node.get_logger().warning(f'action results not delivered: {exc}')
        self.server.destroy()
