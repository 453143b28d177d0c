"""The grasp node's object clouds: receiving ``object_cloud`` cheaply, converting off the
executor, and saying why a cloud cannot be used.

- Subscriptions (:meth:`CloudCache.subscribe`): with ``qos.reliability = best_effort`` (the
  default) ``object_cloud`` is subscribed twice, best-effort and reliable. A reliable publisher
  is matched by both (its large clouds arrive on the reliable one, whatever their size); a
  best-effort publisher only by the first. The copy of a message that arrives on the second
  subscription is recognised (same header and bytes) and dropped. With ``reliable`` only the
  reliable subscription exists (best-effort publishers are not matched).
- A best-effort cloud lost in delivery (large clouds are fragmented; one lost fragment drops
  the cloud) is reported by DDS when the next sample arrives. When a best-effort publisher is
  on the topic, the cache then stores a state whose error says so, and the next request is
  refused (``bad_cloud``) instead of being served from the older cloud.
- The subscription callback only stores the message (no conversion); a conversion thread
  converts the newest one (``pointcloud2_to_arrays``, ``clean_cloud``,
  ``check_object_extent``). A request that arrives first waits for its cloud on the worker.
"""
from __future__ import annotations

import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from sensor_msgs.msg import PointCloud2

from dcgrasp_ros import conversions as conv
from dcgrasp_ros.pointcloud import message_bytes

DUPLICATE_WINDOW_S = 2.0
"""A message on the other subscription within this time of the latest with the same header
and bytes is the same message (a reliable publisher reaches both subscriptions)."""
LOSS_GRACE_S = 0.25
"""A loss reported within this time after a cloud arrived is taken to be of an older sample
(DDS reports a loss when the next sample comes)."""
POLL_S = 0.2


class CloudError(ValueError):
    """The cloud a request would be served from is not usable (result code ``bad_cloud``)."""

    code = 'bad_cloud'


@dataclass
class CloudState:
    """One cloud as received: the message until converted, then usable points or the reason
    they are not usable."""

    seq: int                  # arrival number (1, 2, ...)
    frame_id: str
    stamp: Any                # builtin_interfaces/Time
    received: float           # time.monotonic() at reception
    num_received: int         # width * height of the message
    source: str = 'best_effort'        # the subscription that delivered it ('reliable', ...)
    message: Any = None                # the PointCloud2 until converted (then dropped)
    points: np.ndarray | None = None   # (P, 3) metres, finite, cloud frame
    normals: np.ndarray | None = None  # (P, 3) unit or None (estimated by the pipeline)
    error: str | None = None
    prepared: dict = field(default_factory=dict)  # max_cloud_points -> (points, normals)
    converted: threading.Event = field(default_factory=threading.Event, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def convert(self, log=None) -> None:
        """Convert the message once (whichever thread comes first; the other waits); a bad
        cloud keeps the reason in ``error``. Never raises."""
        with self._lock:
            if self.converted.is_set():
                return
            try:
                self.points, self.normals = convert_cloud(self.message)
            except ValueError as exc:
                self.error = str(exc)
                if log is not None:
                    log.warning(f'unusable cloud in frame {self.frame_id!r}: {exc}',
                                throttle_duration_sec=5.0)
            except Exception:  # conversion must never kill a thread
                self.error = 'cloud conversion failed: ' + traceback.format_exc(limit=1).strip()
                if log is not None:
                    log.error('cloud conversion failed:\n' + traceback.format_exc())
            self.message = None
            self.converted.set()

    def describe(self) -> str:
        return f'frame {self.frame_id!r}, {self.num_received} points'


def convert_cloud(msg: PointCloud2):
    """(points (P, 3), normals (P, 3) or None) of a message, cleaned and checked for the hand;
    ValueError naming the problem."""
    from dcgrasp_ros.core.geometry import check_object_extent, clean_cloud
    points, normals = conv.pointcloud2_to_arrays(msg)
    if points.shape[0] == 0:
        raise ValueError(f'no finite points (message has {int(msg.width) * int(msg.height)} '
                         'points; empty or all NaN)')
    points, normals = clean_cloud(points, normals)
    check_object_extent(points)
    return np.asarray(points), None if normals is None else np.asarray(normals)


def _same_message(a: PointCloud2, b: PointCloud2) -> bool:
    """Same header, layout and bytes (a memory compare: ~10 ms for 5 M points)."""
    if (a.header.frame_id, a.header.stamp.sec, a.header.stamp.nanosec, a.width, a.height,
            a.point_step, a.row_step, len(a.data)) != (
            b.header.frame_id, b.header.stamp.sec, b.header.stamp.nanosec, b.width, b.height,
            b.point_step, b.row_step, len(b.data)):
        return False
    return bool(np.array_equal(message_bytes(a.data), message_bytes(b.data)))


def _stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


class CloudCache:
    """The newest object cloud (thread-safe). The subscription callbacks only store the
    message; a conversion thread converts the newest; the worker thread downsamples it (once
    per cloud and ``max_cloud_points``)."""

    def __init__(self, logger):
        self._log = logger
        self._lock = threading.Lock()
        self._latest: CloudState | None = None
        self._latest_message: PointCloud2 | None = None
        """The latest cloud's message, kept after its conversion for the duplicate check: a
        reliable publisher's copy on the best-effort subscription may arrive after it."""
        self._arrived = 0
        self.seq = 0
        """Clouds received and converted so far (a cloud counts once its conversion ended)."""
        self.lost = 0
        """Best-effort samples DDS reported lost on ``object_cloud``."""
        self._wake = threading.Condition()
        self._pending: CloudState | None = None
        self._stop = threading.Event()
        self._best_effort_publisher: Callable[[], bool] = lambda: True
        self._thread = threading.Thread(target=self._run, name='dcgrasp-clouds', daemon=True)
        self._thread.start()

    @property
    def latest(self) -> CloudState | None:
        """The newest cloud received (possibly still being converted)."""
        with self._lock:
            return self._latest

    # -------------------------------------------------------------- subscriptions (executor)

    def subscribe(self, node, reliable_only: bool, depth: int, topic: str = 'object_cloud'):
        """Create the cloud subscription(s) on ``node`` (see the module docstring)."""
        def qos(reliable: bool) -> QoSProfile:
            return QoSProfile(
                reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST, depth=depth)

        # a best-effort publisher is expected not to match the reliable subscription: no warning
        quiet = SubscriptionEventCallbacks(incompatible_qos=lambda event: None)
        subs = [node.create_subscription(
            PointCloud2, topic, lambda m: self.receive(m, 'reliable'), qos(True),
            event_callbacks=None if reliable_only else quiet)]
        if not reliable_only:
            resolved = node.resolve_topic_name(topic)
            self._best_effort_publisher = lambda: any(
                p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                for p in node.get_publishers_info_by_topic(resolved))
            subs.append(node.create_subscription(
                PointCloud2, topic, lambda m: self.receive(m, 'best_effort'), qos(False),
                event_callbacks=SubscriptionEventCallbacks(message_lost=self.on_lost)))
        return subs

    def receive(self, msg: PointCloud2, source: str = 'best_effort') -> CloudState | None:
        """Store a message for conversion (cheap: no conversion here); None when it is the
        other subscription's copy of the latest, or an older message arriving late on it."""
        now = time.monotonic()
        latest = self.latest
        if latest is not None and latest.source != source \
                and now - latest.received < DUPLICATE_WINDOW_S and self._is_copy(latest, msg):
            return None
        self._arrived += 1
        state = CloudState(seq=self._arrived, frame_id=msg.header.frame_id,
                           stamp=msg.header.stamp, received=now,
                           num_received=int(msg.width) * int(msg.height), source=source,
                           message=msg)
        with self._lock:
            self._latest, self._latest_message = state, msg
        with self._wake:
            self._pending = state  # an older one not yet converted is skipped
            self._wake.notify()
        return state

    def _is_copy(self, latest: CloudState, msg: PointCloud2) -> bool:
        """The other subscription's copy of ``latest`` (same header and bytes, converted or
        not: an unstamped copy arriving after the conversion once counted as a new cloud), or
        an older message of its frame."""
        stamp, old = _stamp_s(msg.header.stamp), _stamp_s(latest.stamp)
        if msg.header.frame_id == latest.frame_id and 0 < stamp < old:
            return True  # newest by header stamp wins
        with self._lock:
            held = self._latest_message if self._latest is latest else None
        return held is not None and _same_message(held, msg)

    def on_lost(self, info) -> None:
        """message_lost on the best-effort subscription: when a best-effort publisher is on
        the topic, a newer cloud than the latest was dropped; the next request says so."""
        self.lost += int(info.total_count_change)
        latest = self.latest
        now = time.monotonic()
        if latest is not None and now - latest.received < LOSS_GRACE_S:
            return  # the loss is of a sample older than the cloud that just came
        if not self._best_effort_publisher():
            return  # reliable publishers only: their clouds arrive on the reliable subscription
        since = 'no cloud was received before' if latest is None else \
            f'the latest received cloud ({latest.describe()}) came {now - latest.received:.1f} s ago'
        state = CloudState(seq=self._arrived + 1, frame_id=latest.frame_id if latest else '',
                           stamp=latest.stamp if latest else conv.as_time(None), received=now,
                           num_received=0, source='lost')
        state.error = (f'{int(info.total_count_change)} newer cloud(s) published best-effort on '
                       f'object_cloud were lost in delivery ({since}); large clouds are sent in '
                       'fragments and best-effort drops a cloud when one is lost: publish the '
                       'cloud with reliable QoS')
        state.converted.set()
        self._log.warning(state.error, throttle_duration_sec=5.0)
        self._arrived += 1
        with self._lock:
            self._latest = state
            self.seq += 1

    # -------------------------------------------------------------- conversion thread

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._wake:
                if self._pending is None:
                    self._wake.wait(timeout=POLL_S)
                state, self._pending = self._pending, None
            if state is not None:
                state.convert(self._log)
                with self._lock:
                    self.seq += 1

    def stop(self, timeout: float = 2.0) -> bool:
        """Stop the conversion thread; False when it is still converting after ``timeout``."""
        self._stop.set()
        with self._wake:
            self._wake.notify()
        self._thread.join(timeout=timeout)
        return not self._thread.is_alive()

    # -------------------------------------------------------------- worker thread

    @staticmethod
    def usable(cloud: CloudState, log=None) -> CloudState:
        """``cloud`` converted (here, if the conversion thread skipped it); CloudError naming
        the cloud and the reason when it is not usable."""
        cloud.convert(log)  # no-op when converted; waits while the conversion thread converts
        # it; converts here when that thread skipped it for a newer cloud
        if cloud.error is not None:
            raise CloudError(f'the latest cloud ({cloud.describe()}) is not usable: '
                             f'{cloud.error}; publish a valid object cloud')
        return cloud

    @staticmethod
    def prepared(cloud: CloudState, max_points: int, log=None):
        """Downsampled (points, normals), cached per cloud; runs on the worker thread.
        CloudError when the cloud is not usable. A big cloud is first presampled as the
        pipeline does (core ``preprocess.presample``: one real point per voxel, bounded time
        for any cloud size), then reduced to ``max_points`` by farthest point sampling."""
        CloudCache.usable(cloud, log)
        if max_points not in cloud.prepared:
            from dcgrasp_ros.core.geometry import downsample
            from dcgrasp_ros.core.pipeline.preprocess import presample
            pts, nrm = presample(cloud.points, cloud.normals, max_points)
            pts, nrm = downsample(pts, nrm, max_points, method='fps',
                                  generator=np.random.default_rng(0))
            cloud.prepared.clear()
            cloud.prepared[max_points] = (pts, nrm)
        return cloud.prepared[max_points]
