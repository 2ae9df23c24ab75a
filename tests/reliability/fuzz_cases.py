"""Hypothesis strategies for bad input: raw HTTP/1.1 requests as bytes, Zenoh queries, Zenoh stream samples.

Each case names its category, so a run can count answers per category. Scans inside cases are built
by numpy from a drawn seed (hypothesis draws the sizes, kinds and the seed; numpy makes the bytes), so
a case of 2,000 points costs one integer of hypothesis' buffer.

A case may set a deadline; `allow_504` is then true when that deadline is short enough to pass before
the answer (a 504 deadline_exceeded is the contract's answer there, not a fault). Every other 5xx is.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from urllib.parse import quote, unquote

import numpy as np
from hypothesis import strategies as st

MODEL = "pointr-terrain"
PREDICT = f"/v1/models/{MODEL}/predict"
INFER = f"/v2/models/{MODEL}/infer"
OCTET = b"application/octet-stream"
SHORT_DEADLINE_MS = 5000.0  # a deadline under this may pass before the answer on a busy machine


# ------------------------------------------------------------------ case types


@dataclass(frozen=True)
class HttpCase:
    """Bytes written to one connection, `pause_s` apart (a slow client), and what may be answered."""

    category: str
    parts: tuple[bytes, ...]
    pause_s: float = 0.0
    allow_504: bool = False
    method: str = "POST"  # HEAD answers carry no body
    sequence: tuple[HttpCase, ...] = ()  # kept-alive: these requests one after another on one connection

    def describe(self, limit: int = 300) -> str:
        if self.sequence:
            return "keepalive[" + " | ".join(c.describe(limit // len(self.sequence)) for c in self.sequence) + "]"
        raw = b"".join(self.parts)
        return f"{self.category}: {raw[:limit]!r}" + (f"... ({len(raw)} bytes)" if len(raw) > limit else "")


@dataclass(frozen=True)
class ZenohQueryCase:
    category: str
    key: str
    parameters: str  # the selector's parameters, `a=b;c=d`
    payload: bytes
    attachment: bytes | None = None
    allow_504: bool = False

    @property
    def selector(self) -> str:
        return f"{self.key}?{self.parameters}" if self.parameters else self.key

    def describe(self, limit: int = 200) -> str:
        return f"{self.category}: {self.selector[:limit]!r} payload {len(self.payload)} B att {self.attachment!r:.80}"


@dataclass(frozen=True)
class StreamCase:
    category: str
    robot: str  # the chunk of robot/<robot>/lidar/points
    payload: bytes
    attachment: bytes | None = None
    meta: dict[str, object] = field(default_factory=dict)

    @property
    def key(self) -> str:
        return f"robot/{self.robot}/lidar/points"

    def describe(self, limit: int = 120) -> str:
        att = None if self.attachment is None else self.attachment[:limit]
        return f"{self.category}: {self.key!r} payload {len(self.payload)} B att {att!r}"


# ------------------------------------------------------------------ scans

SCAN_KINDS = ("good", "nan", "inf", "huge", "denormal", "all_nan", "out_of_roi", "zeros", "random_bits", "few")


def scan(kind: str, n: int, cols: int, seed: int) -> bytes:
    """`n` float32 rows of `cols` values of the given kind (`good`: points in the region of interest)."""
    rng = np.random.default_rng(seed)
    pts = np.zeros((n, cols), np.float32)
    pts[:, 0] = rng.uniform(1, 40, n)
    pts[:, 1] = rng.uniform(-20, 20, n)
    pts[:, 2] = rng.uniform(-1.8, 0.5, n)
    mask = rng.random(n) < rng.uniform(0.05, 0.9)
    if kind == "nan":
        pts[mask, rng.integers(0, cols)] = np.nan
    elif kind == "inf":
        pts[mask, rng.integers(0, 3)] = rng.choice([np.inf, -np.inf])
    elif kind == "huge":
        pts[mask] = rng.choice(np.array([3.4e38, -3.4e38, 1e30, -1e30], np.float32), size=(int(mask.sum()), cols))
    elif kind == "denormal":
        pts[mask] = np.float32(1e-45)
    elif kind == "all_nan":
        pts[:] = np.nan
    elif kind == "out_of_roi":
        pts[:, :3] += np.float32(1e4)
    elif kind == "zeros":
        pts[:] = 0
    elif kind == "random_bits":
        pts = rng.integers(0, 2**32, size=(n, cols), dtype=np.uint64).astype(np.uint32).view(np.float32)
    elif kind == "few":
        pts = pts[: min(n, 31)]
    return pts.astype("<f4").tobytes()


def good_scan(n: int = 2000, seed: int = 0) -> bytes:
    return scan("good", n, 4, seed)


# ------------------------------------------------------------------ HTTP building blocks


def request(
    method: str,
    target: str,
    headers: list[tuple[bytes, bytes]] | None = None,
    body: bytes = b"",
    *,
    length: bool = True,
    version: bytes = b"HTTP/1.1",
) -> bytes:
    """One raw request; `length` adds a true Content-Length (leave it out to write a lying one in `headers`)."""
    lines = [f"{method} {target} ".encode("utf-8", "surrogateescape") + version, b"Host: fuzz"]
    lines += [k + b": " + v for k, v in headers or []]
    if length and (body or method in ("POST", "PUT", "PATCH")):
        lines.append(b"Content-Length: %d" % len(body))
    return b"\r\n".join(lines) + b"\r\n\r\n" + body


def short_deadline(value: object) -> bool:
    """Could `value`, as a client wrote it, be read as a deadline short enough to pass (a 504 then is right)?"""
    try:
        x = float(unquote(value)) if isinstance(value, str) else float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        return False
    return math.isfinite(x) and 0 < x < SHORT_DEADLINE_MS


def rarely(k: int) -> st.SearchStrategy[bool]:
    """True about once in `k` draws. Not `st.integers(0, k - 1) == 0` nor `sampled_from`: hypothesis
    favours bounds and repeats earlier choices, which makes a "1 in 40" case 1 in 4."""
    return st.integers(0, 2**31).map(lambda i: i % k == k // 2)


ODD_TEXT = st.sampled_from(
    [
        "",
        " ",
        "nan",
        "NaN",
        "inf",
        "-inf",
        "Infinity",
        "1e400",
        "-1",
        "0",
        "-0",
        "1e-300",
        "0.0001",
        "0x10",
        "１",
        "²",
        "٣",
        "true",
        "null",
        "[]",
        "{}",
        "%00",
        "%ff",
        "%C2%B2",
        "9" * 5000,
        "predicted",
        "extended",
        "xyz",
        "xyzi",
        "XYZ",
        "xyzi ",
        "1.5",
        "2",
        "500",
        "1e9",
        "3600001",
        "+1",
        "1_000",
        "\u202e",
        "a" * 10_000,
    ]
)
QUERY_VALUE = st.one_of(ODD_TEXT.map(lambda s: quote(s, safe="%")), st.text(max_size=20).map(lambda s: quote(s)))
HEADER_VALUE = st.one_of(
    ODD_TEXT.map(lambda s: s.encode("utf-8")[:8000]),
    st.binary(max_size=40).map(lambda b: bytes(c for c in b if c not in b"\r\n")),
)


@st.composite
def native_lengths(draw: st.DrawFn) -> HttpCase:
    fields = draw(st.sampled_from(["xyzi", "xyz"]))
    n_bytes = draw(
        st.one_of(
            st.integers(0, 64),
            st.integers(0, 40_000),
            st.sampled_from([1, 3, 4, 12, 15, 16, 17, 48 * 16 + 1, (1 << 20) - 1, 1 << 20, (1 << 20) + 1, 800_016]),
        )
    )
    body = good_scan(n_bytes // 16 + 1, draw(st.integers(0, 2**16)))[:n_bytes]
    if n_bytes > len(body):
        body += b"\0" * (n_bytes - len(body))
    q = "" if fields == "xyzi" else "?fields=xyz"
    return HttpCase("native_lengths", (request("POST", PREDICT + q, [(b"Content-Type", OCTET)], body),))


@st.composite
def native_values(draw: st.DrawFn) -> HttpCase:
    kind = draw(st.sampled_from(SCAN_KINDS))
    cols = draw(st.sampled_from([4, 3]))
    n = draw(st.one_of(st.integers(0, 40), st.integers(0, 5000)))
    fields = draw(st.sampled_from(["xyzi", "xyz"]))  # not always the body's layout
    output = draw(st.sampled_from(["predicted", "extended"]))
    body = scan(kind, n, cols, draw(st.integers(0, 2**32 - 1)))
    target = f"{PREDICT}?fields={fields}&output={output}"
    return HttpCase("native_values", (request("POST", target, [(b"Content-Type", OCTET)], body),))


@st.composite
def params(draw: st.DrawFn) -> HttpCase:
    names = st.sampled_from(["fields", "output", "deadline_ms", "version", "x", "fields[]", "", "deadline_ms "])
    pairs = draw(st.lists(st.tuples(names, QUERY_VALUE), min_size=1, max_size=4))
    query = "&".join(f"{k}={v}" for k, v in pairs)
    if draw(st.booleans()):
        query = query.replace("=", "", 1)  # a parameter with no `=`
    headers = [(b"Content-Type", OCTET)]
    allow_504 = any(k.strip() == "deadline_ms" and short_deadline(v) for k, v in pairs)
    if draw(st.booleans()):
        value = draw(HEADER_VALUE)
        headers.append((draw(st.sampled_from([b"X-Deadline-Ms", b"x-deadline-ms", b"X-Deadline-MS"])), value))
        allow_504 |= short_deadline(value.decode("latin-1"))
    base = draw(st.sampled_from([PREDICT, f"/v1/models/{MODEL}/versions/1/predict", INFER]))
    body = good_scan(draw(st.integers(0, 600)), draw(st.integers(0, 99)))
    return HttpCase("params", (request("POST", f"{base}?{query}", headers, body),), allow_504=allow_504)


SEGMENT = st.one_of(
    st.sampled_from(
        [
            MODEL,
            "",
            ".",
            "..",
            "%2e%2e",
            "%00",
            "%C2%B2",
            "a" * 300,
            "nope",
            MODEL.upper(),
            MODEL + "%20",
            "%2F",
            "*",
            "..%2F..%2Fetc%2Fpasswd",
            "%",
            "%zz",
            "~",
            "%EF%BF%BD",
            "a%0d%0aX:1",
        ]
    ),
    st.text(min_size=1, max_size=30).map(lambda s: quote(s, safe="")),
)
VERSION = st.one_of(
    st.integers(-5, 10**6).map(str),
    st.sampled_from(["%C2%B2", "1.0", "1e3", "0x1", "9" * 5000, "-0", "+1", "%201", "%D9%A3", "", "1" * 9, "1" * 10]),
)
TEMPLATES = [
    "/v1/models/{m}/predict",
    "/v1/models/{m}/versions/{v}/predict",
    "/v2/models/{m}/infer",
    "/v2/models/{m}/versions/{v}/infer",
    "/v2/models/{m}",
    "/v2/models/{m}/versions/{v}",
    "/v2/models/{m}/ready",
    "/v2/models/{m}/versions/{v}/ready",
    "/v1/models/{m}",
    "/v1/models",
    "/v2",
    "/metrics",
    "/openapi.json",
    "/v2/health/live",
    "/v2/health/ready",
    "/{m}",
    "//v2//health//live",
    "/v2/health/live/../ready",
    "*",
    "http://fuzz/v2/health/live",
    "/v2/health/live?#frag",
    "/{m}?{m}={m}",
    "/docs",
    "/" + "x" * 20_000,
]


@st.composite
def paths(draw: st.DrawFn) -> HttpCase:
    target = draw(st.sampled_from(TEMPLATES)).format(m=draw(SEGMENT), v=draw(VERSION))
    method = draw(st.sampled_from(["GET", "POST", "PUT", "DELETE", "HEAD", "OPTIONS", "PATCH", "TRACE", "FOO", "get"]))
    headers = [(b"Content-Type", draw(st.sampled_from([OCTET, b"application/json"])))]
    body = b"" if method in ("GET", "HEAD") else good_scan(draw(st.integers(0, 300)))
    return HttpCase("paths", (request(method, target, headers, body),), method=method)


CONTENT_TYPES = st.sampled_from(
    [
        None,
        b"",
        b"application/json",
        b"application/octet-stream; charset=utf-8",
        b"APPLICATION/OCTET-STREAM",
        b"text/plain",
        b"multipart/form-data; boundary=x",
        b"application/octet-stream, text/plain",
        b"\xff\xfe",
        b";",
        b"application/x-www-form-urlencoded",
    ]
)
EXTRA_HEADERS = st.sampled_from(
    [
        (b"Content-Encoding", b"gzip"),
        (b"Content-Encoding", b"br"),
        (b"Content-Encoding", b"identity, gzip"),
        (b"Content-Encoding", b"\xc0"),
        (b"Expect", b"100-continue"),
        (b"Connection", b"close"),
        (b"Connection", b"keep-alive, Upgrade"),
        (b"Upgrade", b"websocket"),
        (b"Upgrade", b"h2c"),
        (b"X-API-Key", b"\xff" * 20),
        (b"Authorization", b"Bearer"),
        (b"Authorization", b"Basic %%%"),
        (b"Host", b"second"),
        (b"Content-Type", b"text/plain"),
        (b"X-Forwarded-For", b"::1, garbage"),
        (b"Transfer-Encoding", b"identity"),
        (b"X-Long", b"v" * 60_000),
        (b"Bad Name", b"x"),
        (b"X-Nul", b"a\0b"),
        (b"\xffname", b"x"),
        (b"X-Fold", b"a\r\n folded"),
        (b"Accept", b"*/*;q=nan"),
        (b"Range", b"bytes=0-1"),
    ]
)


@st.composite
def headers(draw: st.DrawFn) -> HttpCase:
    ctype = draw(CONTENT_TYPES)
    hs = [] if ctype is None else [(b"Content-Type", ctype)]
    hs += draw(st.lists(EXTRA_HEADERS, max_size=3))
    if draw(rarely(10)):
        hs += [(b"X-H%d" % i, b"v") for i in range(draw(st.integers(100, 2000)))]
    target = draw(st.sampled_from([PREDICT, INFER, "/v2/health/ready"]))
    body = good_scan(draw(st.integers(0, 400)), draw(st.integers(0, 99)))
    return HttpCase("headers", (request("POST", target, hs, body),))


@st.composite
def lying_length(draw: st.DrawFn) -> HttpCase:
    body = good_scan(draw(st.integers(1, 400)), draw(st.integers(0, 99)))
    declared = draw(
        st.one_of(
            st.integers(len(body) + 1, len(body) + 100_000).map(str),  # more than is sent: the client then waits
            st.integers(0, len(body) - 1).map(str),  # less: the rest is read as the next request
            st.sampled_from(
                [
                    "-1",
                    "+16",
                    " 16 ",
                    "16, 16",
                    "0x10",
                    "1e3",
                    str(10**20),
                    str(2**63),
                    str(2**64 + 16),
                    "",
                    "abc",
                    "١٦",
                    "16\x00",
                    "0",
                ]
            ),
        )
    )
    hs = [(b"Content-Type", OCTET), (b"Content-Length", declared.encode())]
    if draw(st.booleans()):
        hs.append((b"Content-Length", draw(st.sampled_from([str(len(body)), "0", "1"])).encode()))
    if draw(rarely(4)):
        hs.append((b"Transfer-Encoding", b"chunked"))
    target = draw(st.sampled_from([PREDICT, INFER]))
    return HttpCase("lying_length", (request("POST", target, hs, body, length=False),))


def _chunks(body: bytes, cuts: list[int]) -> list[bytes]:
    edges = sorted({0, len(body), *(c % (len(body) + 1) for c in cuts)})
    return [body[a:b] for a, b in zip(edges, edges[1:], strict=False) if b > a]


@st.composite
def chunked(draw: st.DrawFn) -> HttpCase:
    body = good_scan(draw(st.integers(0, 2500)), draw(st.integers(0, 99)))
    pieces = _chunks(body, draw(st.lists(st.integers(0, 10**6), max_size=6)))
    enc = [
        b"%x" % len(p) + draw(st.sampled_from([b"", b";ext=1", b" ", b";" + b"e" * 5000])) + b"\r\n" + p + b"\r\n"
        for p in pieces
    ]
    flaw = draw(
        st.sampled_from(
            [
                "none",
                "none",
                "no_end",
                "bad_size",
                "short_chunk",
                "huge_size",
                "trailer",
                "negative",
                "bare_lf",
                "after_end",
            ]
        )
    )
    end = b"0\r\n\r\n"
    if flaw == "no_end":
        end = b""  # the client then waits: the body never completes
    elif flaw == "bad_size":
        enc.insert(0, b"zz\r\nab\r\n")
    elif flaw == "short_chunk":
        enc.append(b"ff\r\nshort\r\n")
    elif flaw == "huge_size":
        enc.append(b"ffffffffffffffffff\r\n")
    elif flaw == "trailer":
        end = b"0\r\nX-Trailer: 1\r\n\r\n"
    elif flaw == "negative":
        enc.append(b"-5\r\nabc\r\n")
    elif flaw == "bare_lf":
        enc = [e.replace(b"\r\n", b"\n") for e in enc]
    elif flaw == "after_end":
        end += b"garbage after the last chunk"
    te = draw(
        st.sampled_from([b"chunked", b"chunked", b"Chunked", b"gzip, chunked", b"chunked, identity", b"xchunked"])
    )
    hs = [(b"Content-Type", OCTET), (b"Transfer-Encoding", te)]
    target = draw(st.sampled_from([PREDICT, INFER]))
    return HttpCase("chunked", (request("POST", target, hs, b"".join(enc) + end, length=False),))


@st.composite
def slow(draw: st.DrawFn) -> HttpCase:
    raw = request("POST", PREDICT, [(b"Content-Type", OCTET)], good_scan(draw(st.integers(40, 3000))))
    head_end = raw.index(b"\r\n\r\n") + 4
    where = draw(st.sampled_from(["headers", "body", "both", "stall_body", "stall_headers"]))
    n_parts = draw(st.integers(2, 6))
    pause_s = draw(st.floats(0.02, 0.3))
    if where == "headers":
        cuts = sorted(draw(st.lists(st.integers(1, head_end - 1), min_size=n_parts - 1, max_size=n_parts - 1)))
    elif where == "body":
        cuts = sorted(draw(st.lists(st.integers(head_end, len(raw) - 1), min_size=n_parts - 1, max_size=n_parts - 1)))
    else:
        cuts = sorted(draw(st.lists(st.integers(1, len(raw) - 1), min_size=n_parts - 1, max_size=n_parts - 1)))
    parts = [raw[a:b] for a, b in zip([0, *cuts], [*cuts, len(raw)], strict=True)]
    if where == "stall_body":  # send part of the body, then nothing: the server must time it out
        parts = [raw[: draw(st.integers(head_end, len(raw) - 1))]]
    elif where == "stall_headers":
        parts = [raw[: draw(st.integers(0, head_end - 1))]]
    return HttpCase("slow", tuple(p for p in parts if p) or (b"",), pause_s=pause_s)


JSON_LEAF = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=8))
JSON_ANY = st.recursive(
    JSON_LEAF,
    lambda ch: st.lists(ch, max_size=4) | st.dictionaries(st.text(max_size=6), ch, max_size=4),
    max_leaves=12,
)


def _dumps(obj: object) -> bytes:
    return json.dumps(obj, allow_nan=True).encode()  # NaN and Infinity literals are JSON a client may send


@st.composite
def v2_request(draw: st.DrawFn) -> tuple[dict[str, object], int, int, bool]:
    """A v2 inference request, right or wrong in any part; (request, n, c, allow_504)."""
    n = draw(st.one_of(st.integers(0, 40), st.integers(0, 3000)))
    c = draw(st.sampled_from([4, 4, 3, 5]))
    seed = draw(st.integers(0, 2**16))
    kind = draw(st.sampled_from(SCAN_KINDS))
    values = np.frombuffer(scan(kind, n, c, seed), "<f4").tolist()
    # a few parts broken at a time: near-valid requests reach the deeper checks
    broken = draw(
        st.sets(
            st.sampled_from(["name", "datatype", "shape", "data", "params", "inputs", "outputs", "parameters", "id"]),
            max_size=3,
        )
    )
    inp: dict[str, object] = {
        "name": draw(st.sampled_from(["", "POINTS", "input0"]) | JSON_ANY) if "name" in broken else "points",
        "datatype": draw(st.sampled_from(["FP16", "INT32", "BYTES", "fp32", ""]) | JSON_ANY)
        if "datatype" in broken
        else "FP32",
        "shape": draw(
            st.sampled_from(
                [[n * c], [], [-1, c], [n, c, 1], [2, n, c], [10**30, 4], [True, 4], [n + 0.5, c], [str(n), c]]
            )
            | JSON_ANY
        )
        if "shape" in broken
        else draw(st.sampled_from([[n, c], [1, n, c]])),
    }
    data_kind = (
        draw(st.sampled_from(["short", "nested", "strings", "junk", "binary_size"])) if "data" in broken else "right"
    )
    if data_kind == "right":
        inp["data"] = values
    elif data_kind == "short":
        inp["data"] = values[: draw(st.integers(0, max(0, len(values) - 1)))]
    elif data_kind == "nested":
        inp["data"] = [values[i : i + c] for i in range(0, len(values), c)]
    elif data_kind == "strings":
        inp["data"] = [str(v) for v in values]
    elif data_kind == "junk":
        inp["data"] = draw(JSON_ANY)
    else:
        inp["parameters"] = {"binary_data_size": draw(st.sampled_from([4 * n * c, 0, -1, 4 * n * c + 1, "16"]))}
    if "params" in broken:
        inp["parameters"] = draw(JSON_ANY)
    req: dict[str, object] = {"inputs": [inp]}
    shape = draw(st.sampled_from(["none", "two", "not_list", "empty"])) if "inputs" in broken else "one"
    if shape == "none":
        del req["inputs"]
    elif shape == "two":
        req["inputs"] = [inp, inp]
    elif shape == "not_list":
        req["inputs"] = inp
    elif shape == "empty":
        req["inputs"] = []
    if "outputs" in broken or draw(st.booleans()):
        right = [[{"name": "predicted"}], [{"name": "extended", "parameters": {"binary_data": True}}]]
        wrong = [
            [],
            "predicted",
            [{"name": "nope"}],
            [{"name": ["predicted"]}],
            [{"name": "predicted", "parameters": [1]}],
            [None],
        ]
        req["outputs"] = (
            draw(st.sampled_from(wrong) | JSON_ANY) if "outputs" in broken else draw(st.sampled_from(right))
        )
    allow_504 = False
    if "parameters" in broken or draw(rarely(4)):
        timeout = draw(st.sampled_from([1, 1000, 10**6, 0, -1, "abc", [1], 10**30, True, None]) | JSON_ANY)
        key = draw(st.sampled_from(["timeout", "deadline_ms", "binary_data_output"]))
        req["parameters"] = draw(st.sampled_from([{key: timeout}, [key], key]))
        if isinstance(req["parameters"], dict) and key in ("timeout", "deadline_ms"):
            ms = timeout / 1000 if key == "timeout" and isinstance(timeout, (int, float)) else timeout
            allow_504 = short_deadline(ms)
    if "id" in broken:
        req["id"] = draw(JSON_ANY)
    return req, n, c, allow_504


def bomb(kind: str, size: int) -> bytes:
    """A JSON document built to hurt a parser: nesting, huge numbers, long strings, many keys."""
    if kind == "deep_list":
        return b"[" * size + b"]" * size
    if kind == "deep_object":
        return b'{"a":' * size + b"1" + b"}" * size
    if kind == "deep_unclosed":
        return b"[" * size
    if kind == "huge_int":
        return b'{"inputs":[{"name":"points","datatype":"FP32","shape":[' + b"7" * size + b',4],"data":[0]}]}'
    if kind == "huge_float":
        return b'{"inputs":[{"name":"points","datatype":"FP32","shape":[1,4],"data":[1e' + b"9" * size + b",0,0,0]}]}"
    if kind == "long_string":
        return b'{"inputs":"' + b"x" * size + b'"}'
    if kind == "many_keys":
        return b"{" + b",".join(b'"k%d":%d' % (i, i) for i in range(size)) + b"}"
    if kind == "deep_id":  # a valid request whose id nests deep: it is echoed back in the answer
        head = b'{"id":' + b"[" * size + b"]" * size
        return (
            head
            + b',"inputs":[{"name":"points","datatype":"FP32","shape":[40,4],"data":'
            + _dumps(np.frombuffer(good_scan(40), "<f4").tolist())
            + b"}]}"
        )
    if kind == "invalid_utf8":
        return b'{"inputs":[{"name":"\xff\xfe\xc0"}]}'
    if kind == "bom":
        return b"\xef\xbb\xbf{}"
    if kind == "trailing":
        return b'{"inputs":[]} trailing'
    if kind == "duplicate_keys":
        return b'{"inputs":[],"inputs":[],"inputs":' + b"[]" * size + b"}"
    raise ValueError(kind)


BOMB_KINDS = (
    "deep_list",
    "deep_object",
    "deep_unclosed",
    "huge_int",
    "huge_float",
    "long_string",
    "many_keys",
    "deep_id",
    "invalid_utf8",
    "bom",
    "trailing",
    "duplicate_keys",
)


@st.composite
def v2_json(draw: st.DrawFn) -> HttpCase:
    req, _, _, allow_504 = draw(v2_request())
    ctype = draw(st.sampled_from([b"application/json", b"application/json", OCTET, b"text/plain"]))
    target = draw(st.sampled_from([INFER, INFER, f"/v2/models/{MODEL}/versions/1/infer"]))
    return HttpCase("v2_json", (request("POST", target, [(b"Content-Type", ctype)], _dumps(req)),), allow_504=allow_504)


@st.composite
def v2_bomb(draw: st.DrawFn) -> HttpCase:
    kind = draw(st.sampled_from(BOMB_KINDS))
    size = draw(st.sampled_from([10, 500, 900, 990, 1000, 1100, 3000, 4300, 4301, 20_000, 100_000]))
    hs = [(b"Content-Type", b"application/json")]
    body = bomb(kind, size)
    if draw(st.booleans()):  # the binary extension's path: the bomb is the JSON header
        hs = [(b"Content-Type", OCTET), (b"Inference-Header-Content-Length", b"%d" % len(body))]
        body += good_scan(40)
    return HttpCase("v2_bomb", (request("POST", INFER, hs, body),))


@st.composite
def v2_binary(draw: st.DrawFn) -> HttpCase:
    req, n, c, allow_504 = draw(v2_request())
    inputs = req.get("inputs")
    if isinstance(inputs, list) and inputs and isinstance(inputs[0], dict):
        inputs[0].pop("data", None)
        inputs[0]["parameters"] = {"binary_data_size": draw(st.sampled_from([4 * n * c] * 4 + [0, 4 * n * c - 4]))}
    head = _dumps(req)
    tensor = scan(draw(st.sampled_from(SCAN_KINDS)), n, c, draw(st.integers(0, 99)))
    tensor = tensor[: draw(st.sampled_from([len(tensor)] * 4 + [0, max(0, len(tensor) - 1)]))]
    length = draw(
        st.sampled_from(
            [str(len(head))] * 5
            + [
                "0",
                "-1",
                str(len(head) + 1),
                str(len(head) - 1),
                str(10**30),
                "abc",
                "²",
                f" {len(head)}",
                "1e3",
                "",
                str(len(head) + len(tensor) + 1),
            ]
        )
    )
    hs = [(b"Content-Type", OCTET), (b"Inference-Header-Content-Length", length.encode("utf-8"))]
    return HttpCase("v2_binary", (request("POST", INFER, hs, head + tensor),), allow_504=allow_504)


RAW_FIXED = [
    b"\r\n\r\n",
    b"GET / HTTP/1.1\r\n\r\n",
    b"GET /v2/health/live HTTP/1.0\r\n\r\n",
    b"GET /v2/health/live HTTP/2.0\r\n\r\n",
    b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n",
    b"get /v2/health/live http/1.1\r\nHost: x\r\n\r\n",
    b"GET  /v2/health/live  HTTP/1.1\r\nHost: x\r\n\r\n",
    b"GET\t/v2/health/live\tHTTP/1.1\r\n\r\n",
    b"GET /v2/health/live HTTP/1.1\nHost: x\n\n",
    b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03" + b"\0" * 40,
    b"\0" * 64,
    b"GET /v2/health/live HTTP/1.1\r\nHost: x\r\n\r\n" * 5,
    b"GET /\xff\xfe HTTP/1.1\r\nHost: x\r\n\r\n",
    b"GET /v2/health/live HTTP/9.9\r\nHost: x\r\n\r\n",
    b"POST " + PREDICT.encode() + b" HTTP/1.1\r\n" + b"X: y\r\n" * 10,
    b"",
    b"G",
]


@st.composite
def raw(draw: st.DrawFn) -> HttpCase:
    choice = draw(st.integers(0, 2))
    if choice == 0:
        data = draw(st.sampled_from(RAW_FIXED))
    elif choice == 1:
        data = draw(st.binary(min_size=1, max_size=300))
    else:  # a real request with a few bytes flipped
        data = bytearray(request("POST", PREDICT, [(b"Content-Type", OCTET)], good_scan(draw(st.integers(0, 100)))))
        for pos, val in draw(st.lists(st.tuples(st.integers(0, len(data) - 1), st.integers(0, 255)), max_size=4)):
            data[pos] = val
        data = bytes(data)
    return HttpCase("raw", (data,))


KEPT_ALIVE = st.one_of(native_values(), native_lengths(), params(), v2_json(), v2_bomb(), headers())


@st.composite
def keepalive(draw: st.DrawFn) -> HttpCase:
    seq = draw(st.lists(KEPT_ALIVE, min_size=2, max_size=5))
    live = HttpCase("keepalive", (request("GET", "/v2/health/live"),), method="GET")
    return HttpCase("keepalive", (), sequence=(*seq, live), allow_504=any(c.allow_504 for c in seq))


HTTP_CATEGORIES = {
    "native_lengths": native_lengths(),
    "native_values": native_values(),
    "params": params(),
    "paths": paths(),
    "headers": headers(),
    "lying_length": lying_length(),
    "chunked": chunked(),
    "slow": slow(),
    "v2_json": v2_json(),
    "v2_bomb": v2_bomb(),
    "v2_binary": v2_binary(),
    "raw": raw(),
    "keepalive": keepalive(),
}


def http_cases() -> st.SearchStrategy[HttpCase]:
    """Every category about equally often (one_of draws its branches uniformly)."""
    return st.one_of(list(HTTP_CATEGORIES.values()))


# ------------------------------------------------------------------ Zenoh

CHUNK = st.one_of(
    st.sampled_from([MODEL, "nope", "*", "**", "$*", "a$*", MODEL.upper(), "x" * 2000, "ä b", "..", "%2F", "\u202e"]),
    st.text(
        alphabet=st.characters(blacklist_characters="/*$?#", blacklist_categories=("Cs",)), min_size=1, max_size=30
    ),
)


def _valid_query_key(key: str) -> bool:
    import zenoh  # only where the Zenoh cases are drawn

    try:
        return bool(zenoh.KeyExpr(key).intersects(zenoh.KeyExpr("terrain/*/predict")))
    except Exception:  # noqa: BLE001 - zenoh raises its own error type for a bad key
        return False


GOOD_QUERY_VALUES = {
    "output": ["predicted", "extended"],
    "fields": ["xyzi", "xyz"],
    "version": ["1"],
    "deadline_ms": ["10000", "60000"],
}


@st.composite
def zenoh_queries(draw: st.DrawFn) -> ZenohQueryCase:
    broken = draw(st.sets(st.sampled_from(["key", "params", "payload", "attachment"]), min_size=1, max_size=2))
    key = f"terrain/{MODEL}/predict"
    if "key" in broken:
        key = draw(
            st.one_of(
                CHUNK.map(lambda c: f"terrain/{c}/predict"), st.sampled_from(["terrain/**", "terrain/*/*"])
            ).filter(_valid_query_key)
        )
    pairs = [(k, draw(st.sampled_from(v))) for k, v in GOOD_QUERY_VALUES.items() if draw(st.booleans())]
    if "params" in broken:
        names = st.sampled_from(["output", "fields", "version", "deadline_ms", "x", "output ", "_time"])
        value = st.one_of(
            ODD_TEXT,
            st.text(alphabet=st.characters(blacklist_characters=";&#?=", blacklist_categories=("Cs",)), max_size=12),
        )
        pairs += draw(st.lists(st.tuples(names, value), min_size=1, max_size=3))
    parameters = ";".join(f"{k}={v}" for k, v in pairs)
    cols = 3 if ("fields", "xyz") in pairs else 4
    kind = draw(st.sampled_from(SCAN_KINDS + ("length",))) if "payload" in broken else "good"
    if kind == "length":
        payload = good_scan(200)[: draw(st.integers(0, 3300))]
    else:
        payload = scan(
            kind,
            draw(st.integers(0, 3000) if kind != "good" else st.integers(40, 3000)),
            cols,
            draw(st.integers(0, 2**16)),
        )
    if "payload" in broken and draw(rarely(20)):
        payload = b"\0" * ((1 << 20) + 16)  # over the body limit
    attachment = draw(st.binary(max_size=64) | JSON_ANY.map(_dumps)) if "attachment" in broken else None
    allow_504 = any(k == "deadline_ms" and short_deadline(v) for k, v in pairs)
    category = "zq_" + "+".join(sorted(broken))
    return ZenohQueryCase(category, key, parameters, payload, attachment, allow_504)


ROBOT = st.one_of(
    st.sampled_from(["r1", "r2", "r3", "r4", "r5", "a" * 500, "ä", "0"]),
    st.text(
        alphabet=st.characters(blacklist_characters="/*$?#", blacklist_categories=("Cs",)), min_size=1, max_size=12
    ).filter(lambda s: s.strip() == s and s),
)
ATTACHMENTS = st.one_of(
    st.none(),
    st.binary(max_size=64),
    JSON_ANY.map(_dumps),
    st.fixed_dictionaries(
        {},
        optional={
            "fields": st.sampled_from(["xyzi", "xyz", "XYZ", ""]) | JSON_ANY,
            "seq": st.integers() | JSON_ANY,
            "stamp": st.floats() | JSON_ANY,
        },
    ).map(_dumps),
    st.sampled_from(["deep_list", "deep_object", "huge_int", "long_string", "many_keys", "invalid_utf8"]).flatmap(
        lambda k: st.sampled_from([10, 990, 1000, 3000, 4301, 20_000]).map(lambda n, k=k: bomb(k, n))
    ),
    st.integers(4301, 6000).map(lambda n: b'{"seq":' + b"1" * n + b"}"),
)


@st.composite
def stream_samples(draw: st.DrawFn) -> StreamCase:
    kind = draw(st.sampled_from(SCAN_KINDS + ("length",)))
    if kind == "length":
        payload = good_scan(200)[: draw(st.integers(0, 3300))]
    else:
        payload = scan(kind, draw(st.integers(0, 3000)), draw(st.sampled_from([4, 3])), draw(st.integers(0, 2**16)))
    if draw(rarely(40)):
        payload = b"\0" * ((1 << 20) + 16)
    robot = draw(ROBOT.filter(lambda r: _valid_query_key(f"terrain/{r}/predict")))
    attachment = draw(ATTACHMENTS)
    return StreamCase(f"zs_{kind}" + ("" if attachment is None else "+attachment"), robot, payload, attachment)
