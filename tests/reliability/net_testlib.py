"""Raw-socket helpers of the reliability tests: a small scan, loopback addresses, reading answers by hand
(the tests speak HTTP/1.1 themselves where a client library would hide what the server did)."""

from __future__ import annotations

import socket

import numpy as np


def scan_bytes(n: int = 2000, seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    pts = np.zeros((n, 4), np.float32)
    pts[:, 0] = rng.uniform(1, 40, n)
    pts[:, 1] = rng.uniform(-20, 20, n)
    pts[:, 2] = rng.uniform(-1.8, 0.5, n)
    return pts.tobytes()


def hostport(url: str) -> tuple[str, int]:
    host, port = url.removeprefix("http://").split(":")
    return host, int(port)


def read_answer(s: socket.socket) -> str:
    chunks = []
    while True:
        try:
            data = s.recv(65536)
        except ConnectionResetError:
            break
        if not data:
            break
        chunks.append(data)
        if b"\r\n\r\n" in b"".join(chunks):
            break
    return b"".join(chunks).decode(errors="replace")


def read_response(s: socket.socket) -> bytes:
    """One whole HTTP/1.1 response with a Content-Length (headers and body); fails if the connection closes first."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = s.recv(65536)
        assert chunk, "the connection closed without an answer"
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    length = next(
        int(line.split(b":")[1]) for line in head.split(b"\r\n") if line.lower().startswith(b"content-length")
    )
    while len(body) < length:
        chunk = s.recv(65536)
        assert chunk, "the connection closed in the middle of an answer"
        body += chunk
    return head + b"\r\n\r\n" + body
