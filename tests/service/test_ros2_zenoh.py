"""ROS 2 robots over Zenoh against the real service (`python -m service`, TERRAIN_ROS_ENABLED=true) on loopback.

The robot is a second Zenoh session that behaves as an rmw_zenoh node does (ros2/rmw_zenoh docs/design.md):
node and entity liveliness tokens, PointCloud2 CDR (made by rosbags) on the data key
`0/robot1/lidar/points/sensor_msgs::msg::dds_::PointCloud2_/RIHS01_...`, the 33-byte attachment on every
sample. It subscribes to the two answer topics and reads them back with rosbags.
"""

from __future__ import annotations

import itertools
import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import zenoh
from service_proc import ServiceProcess, free_port
from svc_testlib import FIXTURE_MODEL, export_tiny_net, write_version
from test_ros2_codec import HEADER, Header, Time, cdr, make_cloud

from service.ros2 import keys
from service.ros2.codec import TYPESTORE

pytestmark = pytest.mark.timeout(180)
QOS = keys.qos_keyexpr("best_effort", 5)


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceProcess]:
    tmp = tmp_path_factory.mktemp("ros2_service")
    write_version(tmp / "store", 1, seed=3)
    try:
        svc = ServiceProcess(
            tmp / "store",
            tmp / "service.log",
            timeout_s=60,
            TERRAIN_ROS_ENABLED="true",
            TERRAIN_WARMUP="false",
            TERRAIN_MAX_QUEUE_DELAY_MS="2",
        )
    except RuntimeError as exc:
        pytest.fail(str(exc))
    yield svc
    svc.stop()


class Robot:
    """A ROS 2 node as rmw_zenoh makes one: publishes PointCloud2 on `/<name>/lidar/points` and subscribes to
    the service's two answer topics."""

    def __init__(
        self,
        endpoint: str,
        name: str,
        *,
        domain_id: int = 0,
        scan_topic: str | None = None,
        answer_topics: tuple[str, str] | None = None,
    ) -> None:
        conf = {
            "mode": "peer",
            "connect": {"endpoints": [endpoint]},
            "listen": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}},
        }
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        deadline = time.monotonic() + 10
        while not list(self.session.info.peers_zid()) and not list(self.session.info.routers_zid()):
            assert time.monotonic() < deadline, f"the robot did not connect to {endpoint}"
            time.sleep(0.05)
        self.name = name
        node = keys.NodeName(domain_id, str(self.session.zid()), 0, f"{name}_driver")
        live = self.session.liveliness()
        scan_topic = scan_topic or f"/{name}/lidar/points"
        self.tokens = [
            live.declare_token(node.node_token()),
            live.declare_token(node.entity_token(1, "MP", scan_topic, QOS)),
        ]
        self.gid = keys.gid_of(node.entity_token(1, "MP", scan_topic, QOS))
        self.seq = itertools.count(1)
        self.pub = self.session.declare_publisher(
            keys.topic_key(domain_id, scan_topic), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.answers: list[tuple[str, Any, keys.Attachment]] = []
        self.cv = threading.Condition()
        self.subs = []
        answer_topics = answer_topics or (f"/{name}/terrain/predicted", f"/{name}/terrain/extended")
        for eid, topic in enumerate(answer_topics, start=2):
            self.tokens.append(live.declare_token(node.entity_token(eid, "MS", topic, QOS)))
            self.subs.append(self.session.declare_subscriber(keys.topic_key(domain_id, topic), self._on_answer))
        deadline = time.monotonic() + 10
        while not self.pub.matching_status.matching:  # the service's subscriber has reached us
            assert time.monotonic() < deadline, "no subscriber of the service matches the robot's scan topic"
            time.sleep(0.01)

    def _on_answer(self, sample: zenoh.Sample) -> None:
        msg = TYPESTORE.deserialize_cdr(sample.payload.to_bytes(), keys.POINTCLOUD2)
        att = keys.Attachment.decode(sample.attachment.to_bytes())
        with self.cv:
            self.answers.append((keys.topic_of_key(str(sample.key_expr)), msg, att))
            self.cv.notify_all()

    def publish(self, raw: bytes) -> None:
        self.pub.put(raw, attachment=keys.Attachment(next(self.seq), time.time_ns(), self.gid).encode())

    def wait_for(self, pred: Any, timeout_s: float = 60.0) -> bool:
        with self.cv:
            return self.cv.wait_for(lambda: pred(self.answers), timeout=timeout_s)

    def close(self) -> None:
        for entity in [*self.subs, *self.tokens, self.pub]:
            entity.undeclare()
        self.session.close()


@pytest.fixture
def robot1(service: ServiceProcess) -> Iterator[Robot]:
    robot = Robot(service.zenoh_endpoint, "robot1")
    yield robot
    robot.close()


def metric(service: ServiceProcess, name: str, **labels: str) -> float:
    total = 0.0
    for line in httpx.get(f"{service.url}/metrics", timeout=10).text.splitlines():
        head, _, value = line.rpartition(" ")
        if head.split("{")[0] == name and all(f'{k}="{v}"' in head for k, v in labels.items()):
            total += float(value)
    return total


def points(msg: Any) -> np.ndarray:
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields][:3] == [
        ("x", 0, 7, 1),
        ("y", 4, 7, 1),
        ("z", 8, 7, 1),
    ]
    assert not msg.is_bigendian and msg.point_step == 16 and msg.height == 1
    return np.frombuffer(msg.data.tobytes(), "<f4").reshape(msg.width, 4)


def test_kitti_scan_published_as_rmw_zenoh_does_is_answered_on_both_topics(
    service: ServiceProcess, robot1: Robot, real_scan: np.ndarray
) -> None:
    # a big-endian-data, padded cloud in big-endian CDR: the service must undo both byte orders
    msg = make_cloud(real_scan, intensity=True, data_big_endian=True, point_step=32)
    sent_s = time.time_ns()
    robot1.publish(cdr(msg, little_endian=False))
    assert robot1.wait_for(lambda a: len(a) >= 2), robot1.answers
    by_topic = {topic: (m, att) for topic, m, att in robot1.answers}
    assert set(by_topic) == {"/robot1/terrain/predicted", "/robot1/terrain/extended"}
    pred, pred_att = by_topic["/robot1/terrain/predicted"]
    ext, ext_att = by_topic["/robot1/terrain/extended"]
    for answer, att in ((pred, pred_att), (ext, ext_att)):
        assert answer.header == HEADER  # the input's stamp and frame_id
        assert att.sequence_number == 1 and len(att.source_gid) == 16
        assert sent_s <= att.source_timestamp_ns <= time.time_ns()
    assert pred_att.source_gid != ext_att.source_gid
    assert [f.name for f in pred.fields] == ["x", "y", "z", "confidence"]
    assert [f.name for f in ext.fields] == ["x", "y", "z", "predicted"]

    # the same rows as HTTP gives for the same scan
    http = httpx.post(
        f"{service.url}/v1/models/{FIXTURE_MODEL}/predict",
        content=real_scan.tobytes(),
        timeout=60,
        headers={"Content-Type": "application/octet-stream"},
    )
    assert http.status_code == 200, http.text
    np.testing.assert_array_equal(points(pred), np.frombuffer(http.content, "<f4").reshape(-1, 4))
    ext_rows, n = points(ext), real_scan.shape[0]
    np.testing.assert_array_equal(ext_rows[:n, :3], real_scan[:, :3])
    assert (ext_rows[:n, 3] == 0).all() and (ext_rows[n:, 3] == 1).all()
    np.testing.assert_array_equal(ext_rows[n:, :3], points(pred)[:, :3])
    assert metric(service, "terrain_request_duration_seconds_count", transport="ros2", outcome="ok") >= 1


def test_the_service_is_in_the_ros_graph_as_rmw_zenoh_sees_it(
    service: ServiceProcess, robot1: Robot, real_scan: np.ndarray
) -> None:
    robot1.publish(cdr(make_cloud(real_scan, intensity=False, data_big_endian=False, point_step=16)))
    assert robot1.wait_for(lambda a: len(a) >= 2)
    tokens = [str(r.ok.key_expr) for r in robot1.session.liveliness().get("@ros2_lv/0/**", timeout=10) if r.ok]
    ours = [t.split("/") for t in tokens if t.split("/")[8] == "terrain_extension"]
    kinds = {(p[5], p[9] if len(p) > 9 else None) for p in ours}
    assert kinds >= {
        ("NN", None),
        ("MS", "%robot1%lidar%points"),
        ("MP", "%robot1%terrain%predicted"),
        ("MP", "%robot1%terrain%extended"),
    }, tokens
    for p in ours:
        assert p[:2] == ["@ros2_lv", "0"] and p[6:8] == ["%", "%"]
        if p[5] != "NN":
            assert p[10:] == [keys.POINTCLOUD2_DDS, keys.POINTCLOUD2_HASH, QOS]
    zids = {p[2] for p in ours}
    assert len(zids) == 1 and len({p[4] for p in ours if p[5] != "NN"}) == len(ours) - 1  # one node, unique ids
    # the GID on each answer is the one rmw_zenoh computes from the publisher's token (`ros2 topic info -v`)
    gid_by_topic = {"/".join(p[9].split("%")): keys.gid_of("/".join(p)) for p in ours if p[5] == "MP"}
    for topic, _, att in robot1.answers:
        assert att.source_gid == gid_by_topic[topic], topic


def test_bad_messages_are_counted_and_logged_once_and_the_stream_goes_on(
    service: ServiceProcess, robot1: Robot, real_scan: np.ndarray
) -> None:
    good = make_cloud(real_scan[:20000], intensity=True, data_big_endian=False, point_step=20)
    PointCloud2 = TYPESTORE.types[keys.POINTCLOUD2]
    no_z = PointCloud2(**{**good.__dict__, "fields": [f for f in good.fields if f.name != "z"]})
    short_step = PointCloud2(**{**good.__dict__, "point_step": 8})
    bad = {"bad_cdr": cdr(good)[:5000], "missing_field": cdr(no_z), "bad_layout": cdr(short_step)}
    before = {r: metric(service, "terrain_ros_messages_dropped_total", reason=r) for r in bad}
    for reason, raw in bad.items():  # one at a time: back to back they would replace each other (latest only)
        robot1.publish(raw)
        deadline = time.monotonic() + 20
        while metric(service, "terrain_ros_messages_dropped_total", reason=reason) == before[reason]:
            assert time.monotonic() < deadline, f"the {reason} message was not counted"
            time.sleep(0.05)
    stamped = PointCloud2(**{**good.__dict__, "header": Header(stamp=Time(sec=77, nanosec=0), frame_id="lidar")})
    robot1.publish(cdr(stamped))
    assert robot1.wait_for(lambda a: any(m.header.stamp.sec == 77 for _, m, _ in a)), "no answer after bad messages"
    for r in bad:
        assert metric(service, "terrain_ros_messages_dropped_total", reason=r) - before[r] == 1
    log = service.log_path.read_text()
    assert log.count("message dropped") == 1, log[-3000:]  # once per robot and minute, whatever the reason
    assert service.proc.poll() is None


def test_a_burst_is_answered_latest_only(service: ServiceProcess, robot1: Robot, real_scan: np.ndarray) -> None:
    stale_before = metric(service, "terrain_ros_messages_dropped_total", reason="stale")
    base = make_cloud(real_scan, intensity=True, data_big_endian=False, point_step=16)
    PointCloud2 = TYPESTORE.types[keys.POINTCLOUD2]
    n = 20
    burst = [  # serialized beforehand: published back to back, far faster than the service predicts
        cdr(PointCloud2(**{**base.__dict__, "header": Header(stamp=Time(sec=1000 + i, nanosec=0), frame_id="v")}))
        for i in range(n)
    ]
    for raw in burst:
        robot1.publish(raw)
    assert robot1.wait_for(lambda a: any(m.header.stamp.sec == 1000 + n - 1 for _, m, _ in a))  # the newest
    deadline = time.monotonic() + 20
    while True:  # until every message of the burst is accounted for: answered, or dropped as stale
        stamps = [m.header.stamp.sec for topic, m, _ in robot1.answers if topic.endswith("/predicted")]
        stale = metric(service, "terrain_ros_messages_dropped_total", reason="stale") - stale_before
        if len(stamps) + stale >= n or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert stamps == sorted(stamps)
    assert stale >= 1 and len(stamps) + stale == n, (stamps, stale)


def test_through_a_router_as_ros_users_run_it(tmp_path: Path, real_scan: np.ndarray) -> None:
    """docs/ros2.md's setup: a router (here a Zenoh router session in place of `rmw_zenohd`), the robot a peer
    connected to it, the service a client connected to it; another domain and other topic names."""
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    conf = {"mode": "router", "listen": {"endpoints": [router_ep]}, "scouting": {"multicast": {"enabled": False}}}
    router = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    write_version(tmp_path / "store", 1, seed=3)
    robot = None
    try:
        svc = ServiceProcess(
            tmp_path / "store",
            tmp_path / "service.log",
            timeout_s=60,
            TERRAIN_ROS_ENABLED="true",
            TERRAIN_WARMUP="false",
            TERRAIN_ZENOH_MODE="client",
            TERRAIN_ZENOH_CONNECT=json.dumps([router_ep]),
            TERRAIN_ROS_DOMAIN_ID="3",
            TERRAIN_ROS_INPUT_TOPIC="/*/velodyne_points",
            TERRAIN_ROS_PREDICTED_TOPIC="/*/road",
        )
    except RuntimeError as exc:
        router.close()
        pytest.fail(str(exc))
    try:
        robot = Robot(
            router_ep,
            "rover",
            domain_id=3,
            scan_topic="/rover/velodyne_points",
            answer_topics=("/rover/road", "/rover/terrain/extended"),
        )
        robot.publish(cdr(make_cloud(real_scan, intensity=True, data_big_endian=False, point_step=16)))
        assert robot.wait_for(lambda a: len(a) >= 2), svc.log_tail()
        assert {topic for topic, _, _ in robot.answers} == {"/rover/road", "/rover/terrain/extended"}
        assert all(m.header == HEADER for _, m, _ in robot.answers)
    finally:
        if robot is not None:
            robot.close()
        svc.stop()
        router.close()


def test_ros_settings_are_checked() -> None:
    from pydantic import ValidationError

    from service.config import Settings

    for bad, match in [
        ({"ros_input_topic": "robot/lidar"}, "absolute names"),
        ({"ros_input_topic": "/*/*/points"}, "at most one"),
        ({"ros_predicted_topic": "/fixed/predicted"}, "'\\*' chunk or none"),
        ({"ros_extended_topic": "/*/terrain/predicted"}, "must differ"),
        ({"ros_node_name": "9node"}, "ros_node_name"),
        ({"ros_enabled": True, "zenoh_enabled": False}, "needs zenoh_enabled"),
        ({"ros_domain_id": 300}, "less than or equal"),
    ]:
        with pytest.raises(ValidationError, match=match):
            Settings(**bad)
    single = Settings(ros_input_topic="/velodyne_points", ros_predicted_topic="/road", ros_extended_topic="/cloud")
    assert single.ros_input_topic == "/velodyne_points"


def test_ros_answers_show_on_the_operator_page(service: ServiceProcess, robot1: Robot, real_scan: np.ndarray) -> None:
    robot1.publish(cdr(make_cloud(real_scan, intensity=False, data_big_endian=False, point_step=12)))
    assert robot1.wait_for(lambda a: len(a) >= 2), robot1.answers
    predicted = next(m for topic, m, _ in robot1.answers if topic == "/robot1/terrain/predicted")
    text = ""
    with httpx.stream("GET", f"{service.url}/ui/events", timeout=30) as r:  # the operator page's event stream
        assert r.status_code == 200
        for chunk in r.iter_text():
            text += chunk
            if '"source":"/robot1/lidar/points"' in text and text.endswith("\n\n"):
                break
    frames = [json.loads(line[5:]) for line in text.splitlines() if line.startswith("data:")]
    frame = next(f for f in frames if f["source"] == "/robot1/lidar/points")
    assert frame["kind"] == "ros2" and frame["n_input"] == real_scan.shape[0]
    assert frame["n_predicted"] == predicted.width and frame["model"] == FIXTURE_MODEL


def test_a_refused_cloud_without_intensity_is_labelled_with_the_version_it_went_to(tmp_path: Path) -> None:
    """A store whose latest version needs intensities (v2) answers a PointCloud2 without an intensity field with
    the highest version that takes x, y, z (v1); a refused one is labelled with v1 in the request metrics, as
    over HTTP and Zenoh (tests/service/test_xyz_routing.py)."""
    export_tiny_net(tmp_path / "store", 1, intensity=False)
    export_tiny_net(tmp_path / "store", 2, intensity=True, seed=1)
    try:
        svc = ServiceProcess(tmp_path / "store", tmp_path / "service.log", timeout_s=60,
                             TERRAIN_ROS_ENABLED="true", TERRAIN_WARMUP="false")
    except RuntimeError as exc:
        pytest.fail(str(exc))
    try:
        robot = Robot(svc.zenoh_endpoint, "robot7")
        try:
            few = np.tile(np.array([[5.0, 0.0, -1.0, 0.0]], "<f4"), (10, 1))  # 10 points: 422 too_few_points
            robot.publish(cdr(make_cloud(few, intensity=False, data_big_endian=False, point_step=16)))
            refused = {"transport": "ros2", "outcome": "too_few_points"}
            deadline = time.monotonic() + 30
            while metric(svc, "terrain_request_duration_seconds_count", **refused) == 0:
                assert time.monotonic() < deadline, "the refused cloud was not recorded"
                time.sleep(0.05)
            assert metric(svc, "terrain_request_duration_seconds_count", **refused, version="1") == 1
            assert metric(svc, "terrain_request_duration_seconds_count", **refused, version="2") == 0
        finally:
            robot.close()
    finally:
        svc.stop()
