"""Sends fuzz cases (tests/reliability/fuzz_cases.py) to a running service and judges every answer.

- HTTP: each case on its own raw-socket connection (a kept-alive case: its requests one after another
  on one connection), a few at a time, each with a deadline; no answer by then is a hang.
- Zenoh queries: one `session.get` each; exactly one reply must come back within the deadline.
- Zenoh stream samples: published in batches; every sample must be accounted for, as a published
  prediction or a counted drop (`terrain_stream_frames_dropped_total{reason}`) within the deadline.

A fault is: a 5xx (a 504 deadline_exceeded only where the case asked for a short deadline), a hang, a
connection closed with no answer, a kept-alive connection closed without `Connection: close`, a Zenoh
query with other than one reply or an error that is not the service's JSON. After every batch the
service must be live and ready and answer one good prediction (and, with streams, one good scan).

Cases are drawn with hypothesis (`@given`, generate phase only, a fixed seed), so a run is reproducible.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import httpx
from fuzz_cases import PREDICT, HttpCase, StreamCase, ZenohQueryCase, good_scan
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st

MAX_FAULTS_KEPT = 50


class Hang(Exception):
    """No (complete) answer within the case's deadline."""


@dataclass
class Answer:
    status: int
    headers: dict[bytes, bytes]
    body: bytes

    @property
    def code(self) -> str:
        try:
            value = json.loads(self.body).get("code")
        except (ValueError, AttributeError):
            return "-"  # not the service's JSON error (a server-level 400, a framework 404/405)
        return str(value) if value is not None else "-"

    @property
    def closes(self) -> bool:
        return b"close" in self.headers.get(b"connection", b"").lower()


@dataclass
class Tally:
    """Answers per category and status (and per code), faults, latency, health after each batch."""

    counts: dict[str, Counter[str]] = field(default_factory=lambda: defaultdict(Counter))
    codes: Counter[str] = field(default_factory=Counter)
    n: int = 0
    n_5xx: int = 0
    n_504_allowed: int = 0
    hangs: int = 0
    faults: list[str] = field(default_factory=list)
    n_faults: int = 0
    max_latency_s: float = 0.0
    batches: int = 0
    unhealthy_batches: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def record(self, category: str, status: str, latency_s: float, fault: str | None, code: str = "-") -> None:
        with self._lock:
            self.n += 1
            self.counts[category][status] += 1
            self.codes[f"{status} {code}"] += 1
            self.max_latency_s = max(self.max_latency_s, latency_s)
            if status.startswith("5"):
                self.n_5xx += 1
            if fault is not None:
                self.fault(fault)

    def fault(self, text: str) -> None:
        self.n_faults += 1
        if text.startswith("hang"):
            self.hangs += 1
        if len(self.faults) < MAX_FAULTS_KEPT:
            self.faults.append(text)

    def to_dict(self) -> dict[str, Any]:
        return {
            "requests": self.n,
            "answers_5xx": self.n_5xx,
            "answers_504_deadline_asked": self.n_504_allowed,
            "hangs": self.hangs,
            "faults": self.n_faults,
            "fault_examples": self.faults,
            "max_latency_s": round(self.max_latency_s, 3),
            "batches": self.batches,
            "unhealthy_batches": self.unhealthy_batches,
            "by_category": {c: dict(sorted(v.items())) for c, v in sorted(self.counts.items())},
            "by_status_and_code": dict(sorted(self.codes.items())),
        }


def drive(
    strategy: st.SearchStrategy[Any], n: int, seed: int, batch_size: int, run_batch: Callable[[list[Any]], None]
) -> int:
    """Draw `n` cases from `strategy` with hypothesis (seeded) and hand them to `run_batch` `batch_size` at a time."""
    buf: list[Any] = []
    drawn = 0
    round_ = 0
    while drawn < n:
        want = n - drawn

        @hypothesis_seed(seed + round_)
        @settings(
            max_examples=want,
            phases=[Phase.generate],
            database=None,
            deadline=None,
            suppress_health_check=list(HealthCheck),
        )
        @given(strategy)
        def one(case: Any) -> None:
            nonlocal drawn
            if drawn >= n:
                return
            drawn += 1
            buf.append(case)
            if len(buf) >= batch_size:
                run_batch(buf[:])
                buf.clear()

        one()
        round_ += 1  # hypothesis may stop short of max_examples: draw the rest with the next seed
    if buf:
        run_batch(buf)
    return drawn


# ------------------------------------------------------------------ HTTP


def _recv(sock: socket.socket, deadline: float) -> bytes:
    remaining = deadline - time.monotonic()
    if remaining <= 0:
        raise Hang
    sock.settimeout(remaining)
    try:
        return sock.recv(65536)
    except TimeoutError:
        raise Hang from None
    except (ConnectionResetError, ConnectionAbortedError):
        return b""


def read_answer(sock: socket.socket, deadline: float, head_request: bool = False) -> Answer | None:
    """One whole HTTP response (1xx skipped); None when the connection closes before a status line and headers."""
    buf = b""
    while True:
        while b"\r\n\r\n" not in buf:
            data = _recv(sock, deadline)
            if not data:
                return None
            buf += data
        head, _, rest = buf.partition(b"\r\n\r\n")
        status_line, *lines = head.split(b"\r\n")
        status = int(status_line.split()[1])
        hdrs = {k.strip().lower(): v.strip() for k, _, v in (line.partition(b":") for line in lines)}
        if 100 <= status < 200:
            buf = rest
            continue
        break
    body = rest
    if head_request or status in (204, 304):
        return Answer(status, hdrs, b"")
    if b"content-length" in hdrs:
        n = int(hdrs[b"content-length"])
        while len(body) < n:
            data = _recv(sock, deadline)
            if not data:
                raise Hang  # a cut answer: as bad as none
            body += data
        return Answer(status, hdrs, body[:n])
    if b"chunked" in hdrs.get(b"transfer-encoding", b""):
        while not body.endswith(b"0\r\n\r\n"):
            data = _recv(sock, deadline)
            if not data:
                raise Hang
            body += data
        return Answer(status, hdrs, body)
    while data := _recv(sock, deadline):  # no length: the body ends with the connection
        body += data
    return Answer(status, hdrs, body)


def _send(sock: socket.socket, parts: Sequence[bytes], pause_s: float, deadline: float) -> None:
    for i, part in enumerate(parts):
        if i and pause_s:
            time.sleep(pause_s)
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise Hang
        sock.settimeout(remaining)
        try:
            sock.sendall(part)
        except TimeoutError:
            raise Hang from None
        except OSError:
            return  # the server closed early (it answered already): read what it said


def judge(case: HttpCase, answer: Answer | None) -> tuple[str, str | None]:
    """(status text, fault or None) of one answer."""
    if answer is None:
        return "closed", f"closed with no answer: {case.describe()}"
    if answer.status >= 500:
        if case.allow_504 and answer.status == 504 and answer.code == "deadline_exceeded":
            return str(answer.status), None
        return str(answer.status), f"{answer.status} {answer.body[:200]!r}: {case.describe()}"
    return str(answer.status), None


def exchange(addr: tuple[str, int], case: HttpCase, tally: Tally, timeout_s: float) -> None:
    """Send one case (its own connection; a kept-alive one: its requests in turn) and record each answer."""
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    steps = case.sequence or (case,)
    sock: socket.socket | None = None
    try:
        for i, step in enumerate(steps):
            fresh = sock is None
            if sock is None:
                sock = socket.create_connection(addr, timeout=timeout_s)
            t_step = time.monotonic()
            try:
                _send(sock, step.parts, step.pause_s, deadline)
                answer = read_answer(sock, deadline, head_request=step.method == "HEAD")
            except Hang:
                tally.record(
                    case.category,
                    "hang",
                    time.monotonic() - t_step,
                    f"hang: no answer within {timeout_s:g} s: {step.describe()}",
                )
                return
            status, fault = judge(step, answer)
            if answer is None and not fresh:
                prev = steps[i - 1].describe(120)
                fault = f"kept-alive connection closed without Connection: close after {prev}; next: {step.describe()}"
            if status == "504" and fault is None:
                tally.n_504_allowed += 1
            tally.record(
                case.category, status, time.monotonic() - t_step, fault, answer.code if answer is not None else "-"
            )
            if answer is None or answer.closes:
                sock.close()
                sock = None
    finally:
        if sock is not None:
            sock.close()


@dataclass
class HttpTarget:
    url: str
    alive: Callable[[], bool] = lambda: True  # e.g. the service process has not exited

    @property
    def addr(self) -> tuple[str, int]:
        host, port = self.url.removeprefix("http://").split(":")
        return host, int(port)


def health_problem(target: HttpTarget, timeout_s: float = 10.0) -> str | None:
    """None when the service is live, ready and answers one good prediction; else what is wrong."""
    if not target.alive():
        return "the service process exited"
    try:
        with httpx.Client(base_url=target.url, timeout=timeout_s) as c:
            for path in ("/v2/health/live", "/v2/health/ready"):
                r = c.get(path)
                if r.status_code != 200:
                    return f"{path} answered {r.status_code}"
            r = c.post(PREDICT, content=good_scan(), headers={"Content-Type": "application/octet-stream"})
            if r.status_code != 200:
                return f"a good prediction answered {r.status_code} {r.text[:200]}"
    except httpx.HTTPError as exc:
        return f"health check failed: {exc!r}"
    return None


def run_http(target: HttpTarget, cases: Iterable[HttpCase], tally: Tally, *, workers: int, timeout_s: float) -> None:
    """One batch: the cases, `workers` at a time, then the health check."""
    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(lambda c: exchange(target.addr, c, tally, timeout_s), cases))
    tally.batches += 1
    problem = health_problem(target)
    if problem is not None:
        tally.unhealthy_batches += 1
        tally.fault(f"unhealthy after batch {tally.batches}: {problem}")


# ------------------------------------------------------------------ Zenoh queries


def query(session: Any, case: ZenohQueryCase, tally: Tally, timeout_s: float) -> bool:
    """Send one query and record its reply; False when the Zenoh client itself refused to send it."""
    t0 = time.monotonic()
    try:
        replies = list(session.get(case.selector, payload=case.payload, attachment=case.attachment, timeout=timeout_s))
    except Exception:  # noqa: BLE001 - the client library refused the selector: nothing reached the service
        return False
    latency = time.monotonic() - t0
    if len(replies) != 1:
        what = "hang: no reply" if not replies else f"{len(replies)} replies"
        tally.record(case.category, "hang" if not replies else "many", latency, f"{what}: {case.describe()}")
        return True
    reply = replies[0]
    if reply.ok is not None:
        tally.record(case.category, "200", latency, None)
        return True
    raw = reply.err.payload.to_bytes()
    try:
        err = json.loads(raw)
        status, code = int(err["status"]), str(err["code"])
    except (ValueError, KeyError, TypeError):
        tally.record(case.category, "bad_error", latency, f"reply_err is not the service's JSON {raw[:120]!r}")
        return True
    fault = None
    if status >= 500:
        if case.allow_504 and status == 504 and code == "deadline_exceeded":
            tally.n_504_allowed += 1
        else:
            fault = f"{status} {raw[:200]!r}: {case.describe()}"
    tally.record(case.category, str(status), latency, fault, code)
    return True


def run_queries(
    session: Any, target: HttpTarget, cases: Iterable[ZenohQueryCase], tally: Tally, *, workers: int, timeout_s: float
) -> int:
    """One batch of queries, then the health check; the number the Zenoh client really sent."""
    with ThreadPoolExecutor(workers) as pool:
        sent = sum(pool.map(lambda c: query(session, c, tally, timeout_s), cases))
    tally.batches += 1
    problem = health_problem(target) or good_query_problem(session, timeout_s)
    if problem is not None:
        tally.unhealthy_batches += 1
        tally.fault(f"unhealthy after query batch {tally.batches}: {problem}")
    return sent


def good_query_problem(session: Any, timeout_s: float) -> str | None:
    replies = list(session.get("terrain/pointr-terrain/predict", payload=good_scan(), timeout=timeout_s))
    if len(replies) != 1 or replies[0].ok is None:
        return f"a good query got {len(replies)} replies" + ("" if not replies else f" ({replies[0].err})")
    return None


# ------------------------------------------------------------------ Zenoh streams

HEALTH_ROBOT = "fuzz-health"


def dropped_by_reason(url: str) -> Counter[str]:
    text = httpx.get(f"{url}/metrics", timeout=10).text
    out: Counter[str] = Counter()
    for line in text.splitlines():
        if line.startswith("terrain_stream_frames_dropped_total{"):
            head, _, value = line.rpartition(" ")
            reason = head.split('reason="', 1)[1].split('"', 1)[0]
            out[reason] += int(float(value))
    return out


class StreamWatch:
    """Counts the service's published predictions per robot (subscriber on robot/*/terrain/predicted)."""

    def __init__(self, session: Any) -> None:
        self.published: Counter[str] = Counter()
        self.seqs: list[Any] = []
        self.cv = threading.Condition()
        self.sub = session.declare_subscriber("robot/*/terrain/predicted", self._on)

    def _on(self, sample: Any) -> None:
        robot = str(sample.key_expr).split("/")[1]
        seq = None
        if robot == HEALTH_ROBOT and sample.attachment is not None:
            seq = json.loads(sample.attachment.to_bytes()).get("seq")
        with self.cv:
            self.published[robot] += 1
            if seq is not None:
                self.seqs.append(seq)
            self.cv.notify_all()

    def fuzz_published(self) -> int:
        with self.cv:
            return sum(v for k, v in self.published.items() if k != HEALTH_ROBOT)

    def wait(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        with self.cv:
            return self.cv.wait_for(pred, timeout=timeout_s)

    def close(self) -> None:
        self.sub.undeclare()


def run_stream_batch(
    session: Any,
    watch: StreamWatch,
    target: HttpTarget,
    cases: Sequence[StreamCase],
    tally: Tally,
    *,
    timeout_s: float,
    batch_no: int,
) -> None:
    """Publish the batch's samples one at a time: each must be published-for or counted as dropped in time.

    One at a time, so that each sample reaches the pipeline (back to back, latest-only would drop most
    as stale before they are looked at) and each outcome belongs to its sample's category.
    """
    import zenoh

    for case in cases:
        drops0, pub0 = dropped_by_reason(target.url), watch.fuzz_published()
        t0 = time.monotonic()
        session.put(
            case.key, case.payload, attachment=case.attachment, congestion_control=zenoh.CongestionControl.BLOCK
        )
        outcome = None
        while outcome is None and time.monotonic() - t0 < timeout_s:
            if watch.fuzz_published() > pub0:
                outcome = "published"
            elif drops := dropped_by_reason(target.url) - drops0:
                outcome = "dropped " + ",".join(sorted(drops))
            else:
                time.sleep(0.01)
        latency = time.monotonic() - t0
        if outcome is None:
            tally.record(
                case.category,
                "hang",
                latency,
                f"hang: a stream sample neither answered nor counted within {timeout_s:g} s: {case.describe()}",
            )
        else:
            fault = (
                f"stream sample dropped as a fault ({outcome}): {case.describe()}"
                if any(r in outcome for r in ("internal_error", "publish_failed"))
                else None
            )
            tally.record(case.category, outcome, latency, fault)
    tally.batches += 1
    problem = health_problem(target)
    if problem is None:
        session.put(
            f"robot/{HEALTH_ROBOT}/lidar/points",
            good_scan(),
            attachment=json.dumps({"seq": batch_no}),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        if not watch.wait(lambda: batch_no in watch.seqs, timeout_s):
            problem = "a good stream scan got no prediction"
    if problem is not None:
        tally.unhealthy_batches += 1
        tally.fault(f"unhealthy after stream batch {tally.batches}: {problem}")


def open_peer(endpoint: str, timeout_s: float = 10.0) -> Any:
    """A Zenoh peer session connected to `endpoint` (scouting off), like a robot."""
    import zenoh

    conf = {
        "mode": "peer",
        "connect": {"endpoints": [endpoint]},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
    }
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    end = time.monotonic() + timeout_s
    while not list(session.info.peers_zid()):
        if time.monotonic() > end:
            session.close()
            raise RuntimeError(f"the Zenoh client did not connect to {endpoint}")
        time.sleep(0.05)
    pub = session.declare_publisher(f"robot/{HEALTH_ROBOT}/lidar/points")
    while not pub.matching_status.matching:  # the service's stream subscription is known here
        if time.monotonic() > end:
            raise RuntimeError("the service's stream subscriber did not appear")
        time.sleep(0.02)
    pub.undeclare()
    return session


# ------------------------------------------------------------------ the whole run


@dataclass
class FuzzPlan:
    n_http: int
    n_queries: int
    n_samples: int
    seed: int = 0
    batch_http: int = 500
    batch_queries: int = 200
    batch_samples: int = 100
    workers: int = 8
    timeout_s: float = 10.0


def run_all(plan: FuzzPlan, target: HttpTarget, zenoh_endpoint: str | None) -> dict[str, Any]:
    """Run the plan; a dict of the HTTP, query and stream tallies and the wall time of each part."""
    from fuzz_cases import http_cases, stream_samples, zenoh_queries

    out: dict[str, Any] = {"seed": plan.seed}
    problem = health_problem(target)
    if problem is not None:
        raise RuntimeError(f"the service is not healthy before fuzzing: {problem}")
    http = Tally()
    t0 = time.monotonic()
    drive(
        http_cases(),
        plan.n_http,
        plan.seed,
        plan.batch_http,
        lambda b: run_http(target, b, http, workers=plan.workers, timeout_s=plan.timeout_s),
    )
    out["http"] = {**http.to_dict(), "duration_s": round(time.monotonic() - t0, 1)}
    if zenoh_endpoint is None:
        return out
    session = open_peer(zenoh_endpoint)
    try:
        queries = Tally()
        t0 = time.monotonic()
        sent = 0
        round_ = 0
        while sent < plan.n_queries:  # cases the Zenoh client refuses (its own key checks) do not count
            want = plan.n_queries - sent

            def batch(b: list[ZenohQueryCase]) -> None:
                nonlocal sent
                sent += run_queries(session, target, b, queries, workers=min(4, plan.workers), timeout_s=plan.timeout_s)

            drive(zenoh_queries(), want, plan.seed + 1000 * (round_ + 1), plan.batch_queries, batch)
            round_ += 1
        out["zenoh_queries"] = {**queries.to_dict(), "duration_s": round(time.monotonic() - t0, 1)}
        streams = Tally()
        watch = StreamWatch(session)
        t0 = time.monotonic()
        batch_no = 0

        def stream_batch(b: list[StreamCase]) -> None:
            nonlocal batch_no
            batch_no += 1
            run_stream_batch(session, watch, target, b, streams, timeout_s=plan.timeout_s, batch_no=batch_no)

        drive(stream_samples(), plan.n_samples, plan.seed + 7, plan.batch_samples, stream_batch)
        watch.close()
        out["zenoh_streams"] = {**streams.to_dict(), "duration_s": round(time.monotonic() - t0, 1)}
    finally:
        session.close()
    return out


# Short limits, so that the slow and stalled cases end in about a second; small bodies, so that the
# cases over the limits are cheap to build. Everything else is the service's default.
FUZZ_SERVICE_ENV = {
    "TERRAIN_UPLOAD_GRACE_S": "0.3",
    "TERRAIN_HEADER_TIMEOUT_S": "1.0",
    "TERRAIN_BODY_TIMEOUT_S": "2.0",
    "TERRAIN_MAX_BODY_BYTES": str(1 << 20),
    "TERRAIN_MAX_POINTS": "50000",
    "TERRAIN_TORCH_THREADS": "1",
    "TERRAIN_MAX_QUEUE_DELAY_MS": "2",
    "TERRAIN_WARMUP": "false",
}
