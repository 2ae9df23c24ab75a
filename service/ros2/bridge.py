"""Robots' ROS 2 PointCloud2 topics in, the predicted road and the extended cloud out, on the service's Zenoh session.

One subscriber on the input topic's data key (`/*/lidar/points` -> `0/*/lidar/points/<PointCloud2>/<hash>`)
feeds the streams' latest-only scheduler (service/zenoh_streams.py), so a robot publishing faster than the
model runs has at most one scan in flight and one waiting, the newer replacing the older. Each scan is
decoded (service/ros2/codec.py), predicted once for both outputs by the shared pipeline, and published
on the robot's two answer topics with the input's header and rmw_zenoh's attachment.

The service appears in the ROS graph as one node: a node liveliness token at start, and for each robot
seen, a subscription token on its input topic and a publisher token on each answer topic, which is what
`ros2 topic list/echo` under rmw_zenoh use to find them. Robots are kept in an LRU of `MAX_ROBOTS`
(their publishers and tokens undeclared on eviction), so nothing grows with the robots that come and go.

Threads: the Zenoh callback only copies the sample and offers it; decoding, declarations and publishing
run on a small pool, the prediction on the service loop. Bad messages are counted in
`terrain_ros_messages_dropped_total{reason}` and logged at most once per robot and minute; they never
stop the stream.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import threading
import time
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import zenoh

from service.config import Settings
from service.contract import OUTPUTS, PredictRequest, PredictResult
from service.errors import ServiceError
from service.operator_view import OperatorView
from service.ros2 import codec
from service.ros2.keys import Attachment, NodeName, gid_of, qos_keyexpr, topic_key, topic_of_key
from service.zenoh_streams import LatestOnlyScheduler, StreamFrame

log = logging.getLogger(__name__)

MAX_ROBOTS = 256  # robots declared at once (each: 3 tokens, 2 publishers) and streams in flight
LOG_INTERVAL_S = 60.0  # a robot's dropped messages are logged at most this often
_IO_THREADS = 2
_TRANSPORT = "ros2"  # the transport label of terrain_request_duration_seconds


@dataclass
class _Output:
    topic: str
    publisher: Any  # zenoh.Publisher
    token: Any  # zenoh.LivelinessToken of the MP entity
    gid: bytes
    seq: int = 0  # rmw_zenoh numbers each publisher's samples from 1


@dataclass
class _Robot:
    input_topic: str
    sub_token: Any  # zenoh.LivelinessToken of the MS entity on the input topic
    outputs: dict[str, _Output] = field(default_factory=dict)

    def undeclare(self) -> None:
        for entity in [
            self.sub_token,
            *(o.token for o in self.outputs.values()),
            *(o.publisher for o in self.outputs.values()),
        ]:
            try:
                entity.undeclare()
            except zenoh.ZError:  # already gone with the session
                pass


class RosBridge:
    """Serves `Pipeline.predict` to ROS 2 robots over `session` (rmw_zenoh's wire format)."""

    def __init__(
        self,
        session: zenoh.Session,
        settings: Settings,
        pipeline: Any,
        loop: asyncio.AbstractEventLoop,
        metrics: Any,
        view: OperatorView | None = None,
    ) -> None:
        self._session = session
        self._view = view  # the operator page's hub: offered each published result
        self._settings = settings
        self._pipeline = pipeline
        self._loop = loop
        self._metrics = metrics
        self._node = NodeName(settings.ros_domain_id, str(session.zid()), nid=0, name=settings.ros_node_name)
        self._qos = qos_keyexpr(settings.ros_reliability, settings.ros_history_depth)
        self._io = ThreadPoolExecutor(_IO_THREADS, thread_name_prefix="ros2-io")
        self._eids = itertools.count(1)  # entity ids within the node; the node itself is 0
        self._robots: OrderedDict[str, _Robot] = OrderedDict()  # by input topic, least recently used first
        self._lock = threading.Lock()  # the robots; held while declaring, so never taken on a Zenoh thread
        self._log_lock = threading.Lock()  # the log throttle, also used from Zenoh's callback thread
        self._last_log: dict[str, float] = {}
        self._robot_chunk = settings.ros_input_topic.split("/").index("*") if "*" in settings.ros_input_topic else -1
        self._scheduler: LatestOnlyScheduler | None = None
        self._subscriber: Any = None
        self._node_token: Any = None

    @property
    def input_key(self) -> str:
        return topic_key(self._settings.ros_domain_id, self._settings.ros_input_topic)

    def start(self) -> None:
        self._node_token = self._session.liveliness().declare_token(self._node.node_token())
        self._scheduler = LatestOnlyScheduler(self._loop, self._process, self._count_drop, max_streams=MAX_ROBOTS)
        self._subscriber = self._session.declare_subscriber(self.input_key, self._on_sample)
        s = self._settings
        log.info(
            "ROS 2 (rmw_zenoh, domain %d) node %s: %s -> %s, %s (%s)",
            s.ros_domain_id,
            s.ros_node_name,
            s.ros_input_topic,
            s.ros_predicted_topic,
            s.ros_extended_topic,
            s.ros_reliability,
        )

    def stop(self, timeout_s: float | None = None) -> None:
        """Stop taking scans, finish the accepted ones (up to `timeout_s`), leave the ROS graph. Not on the loop."""
        timeout = self._settings.graceful_timeout_s if timeout_s is None else timeout_s
        if self._subscriber is not None:
            try:
                self._subscriber.undeclare()
            except zenoh.ZError:
                pass
            self._subscriber = None
        if self._scheduler is not None:
            self._scheduler.close()
            if not self._scheduler.wait_idle(timeout):
                log.warning("ROS 2 stop: scans still in flight after %.1f s", timeout)
        self._io.shutdown(wait=True, cancel_futures=False)
        with self._lock:
            robots = list(self._robots.values())
            self._robots.clear()
        for robot in robots:
            robot.undeclare()
        if self._node_token is not None:
            try:
                self._node_token.undeclare()
            except zenoh.ZError:
                pass
            self._node_token = None
        log.info("ROS 2 bridge stopped")

    # ------------------------------------------------------------------ Zenoh thread

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Copy the message out and offer it to the scheduler; never raises, never blocks."""
        try:
            key = str(sample.key_expr)
            payload = sample.payload.to_bytes()
            if len(payload) > self._settings.max_body_bytes:
                self._drop(
                    key,
                    "too_large",
                    f"{len(payload)}-byte message over the {self._settings.max_body_bytes}-"
                    "byte limit (TERRAIN_MAX_BODY_BYTES)",
                )
                return
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            if self._scheduler is not None:
                self._scheduler.offer(StreamFrame(key=key, payload=payload, attachment=attachment))
        except Exception:  # noqa: BLE001 - a Zenoh callback must never raise
            log.exception("ROS 2 sample on %s: unexpected error", sample.key_expr)
            self._count_drop("internal_error")

    # ------------------------------------------------------------------ loop

    async def _process(self, frame: StreamFrame) -> None:
        loop = asyncio.get_running_loop()
        try:
            robot, cloud = await loop.run_in_executor(self._io, self._prepare, frame.key, frame.payload)
        except codec.PointCloudError as exc:
            self._drop(frame.key, exc.reason, exc.detail)
            return
        s = self._settings
        req = PredictRequest(s.ros_model, outputs=OUTPUTS, fields=cloud.fields, received_at=frame.received_s)
        try:
            results = await self._pipeline.predict(req, cloud.points)
        except ServiceError as exc:
            self._record(exc, frame.received_s, xyz_only=cloud.fields == "xyz")
            self._drop(frame.key, exc.code, exc.detail)
            return
        except Exception as exc:  # noqa: BLE001 - one broken scan must not end the stream
            log.exception("ROS 2 %s: unexpected error in the pipeline", frame.key)
            self._drop(frame.key, "internal_error", f"{type(exc).__name__}: {exc}")
            return
        self._record(results[0], frame.received_s)
        try:
            await loop.run_in_executor(self._io, self._publish, robot, cloud.header, results)
        except Exception as exc:  # noqa: BLE001 - a failed put (session closing) loses this scan only
            self._drop(frame.key, "publish_failed", repr(exc))
            return
        if self._view is not None:
            self._view.offer(topic_of_key(frame.key), "ros2", cloud.points, cloud.fields, results[0])

    # ------------------------------------------------------------------ IO threads

    def _prepare(self, key: str, payload: bytes) -> tuple[_Robot, codec.Cloud]:
        """The robot's entities (declared on its first message) and the decoded cloud."""
        return self._robot(topic_of_key(key)), codec.decode(payload)

    def _robot(self, input_topic: str) -> _Robot:
        with self._lock:
            robot = self._robots.get(input_topic)
            if robot is not None:
                self._robots.move_to_end(input_topic)
                return robot
            robot = self._declare(input_topic)
            self._robots[input_topic] = robot
            evicted = self._robots.popitem(last=False)[1] if len(self._robots) > MAX_ROBOTS else None
        if evicted is not None:
            evicted.undeclare()
        return robot

    def _declare(self, input_topic: str) -> _Robot:
        s = self._settings
        name = input_topic.split("/")[self._robot_chunk] if self._robot_chunk >= 0 else ""
        liveliness = self._session.liveliness()
        sub_token = liveliness.declare_token(self._node.entity_token(next(self._eids), "MS", input_topic, self._qos))
        robot = _Robot(input_topic, sub_token)
        for output, pattern in (("predicted", s.ros_predicted_topic), ("extended", s.ros_extended_topic)):
            topic = pattern.replace("*", name)
            token = self._node.entity_token(next(self._eids), "MP", topic, self._qos)
            # The QoS the token announces is TERRAIN_ROS_RELIABILITY; Zenoh itself always carries the answers
            # reliable with BLOCK. Zenoh treats a best-effort or DROP message as droppable at any momentary queue
            # congestion, and a multi-MB cloud (dozens of fragments) is then lost whole: seen here as answers that
            # never came on a busy machine. No subscriber can tell (rmw_zenoh: any publisher matches any
            # subscription), and latest-only bounds what may wait to one scan per robot.
            pub = self._session.declare_publisher(
                topic_key(s.ros_domain_id, topic),
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
            robot.outputs[output] = _Output(topic, pub, liveliness.declare_token(token), gid_of(token))
        log.info("ROS 2 robot on %s: answering on %s", input_topic, [o.topic for o in robot.outputs.values()])
        return robot

    def _publish(self, robot: _Robot, header: Any, results: list[PredictResult]) -> None:
        for output, result in zip(OUTPUTS, results, strict=True):
            out = robot.outputs[output]
            raw = codec.encode(header, result.rows, result.fields)
            out.seq += 1
            out.publisher.put(raw, attachment=Attachment(out.seq, time.time_ns(), out.gid).encode())

    # ------------------------------------------------------------------ accounting

    def _count_drop(self, reason: str) -> None:
        try:
            self._metrics.ros_message_dropped(reason)
        except Exception:  # noqa: BLE001 - metrics must never break the bridge
            log.debug("could not count a dropped ROS 2 message", exc_info=True)

    def _drop(self, key: str, reason: str, detail: str) -> None:
        """Count a message that gets no answer; log it unless this robot's topic was logged within a minute."""
        self._count_drop(reason)
        now = time.monotonic()
        with self._log_lock:
            if now - self._last_log.get(key, -1e9) < LOG_INTERVAL_S:
                return
            if len(self._last_log) > 4 * MAX_ROBOTS:  # bounded, like everything else per robot
                self._last_log.clear()
            self._last_log[key] = now
        log.warning(
            "ROS 2 %s: message dropped (%s): %s (further drops of this topic are counted in "
            "terrain_ros_messages_dropped_total and logged again in %.0f s)",
            key,
            reason,
            detail,
            LOG_INTERVAL_S,
        )

    def _record(self, outcome: PredictResult | ServiceError, received_s: float, *, xyz_only: bool = False) -> None:
        """The one record of each message; a refused cloud without intensity is labelled with the version it
        would have gone to (`latest_xyz`), as over HTTP."""
        try:
            if isinstance(outcome, PredictResult):
                self._metrics.observe_result(_TRANSPORT, outcome)
            else:
                labels = self._pipeline.store.metric_labels(self._settings.ros_model, None, xyz_only=xyz_only)
                self._metrics.observe_error(_TRANSPORT, outcome, time.monotonic() - received_s, *labels)
        except Exception:  # noqa: BLE001 - metrics must never break the bridge
            log.debug("could not record a ROS 2 request", exc_info=True)
