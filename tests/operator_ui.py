"""Robots and a browser for the operator page (/ui): shared by its tests and bench/bench_ui.py
(importable as `operator_ui`: tests/ is on pytest's path; bench scripts add it).

- `RobotFleet`: robots publishing real KITTI scans on `robot/<id>/lidar/points` at a fixed rate, over Zenoh
- `launch_chromium()`: the system's headless Chromium driven by Playwright (no browser download), or a skip reason
- `open_operator_page(browser, url, key)`: /ui loaded, the key typed into its field, streaming
- `robot_cards(page)` / `green_pixels(page, selector)`: what the page shows, read from its DOM and canvas pixels
"""

from __future__ import annotations

import json
import shutil
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
SCANS = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences" / "00" / "velodyne"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# every host name resolves to nothing except the service's loopback address: the page must need no internet
OFFLINE = "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1"
# the page's prediction colour (#2ecc40) on its white background, with room for anti-aliasing
GREEN_JS = "(r, g, b) => g > 150 && r < 120 && b < 140"


def load_scans(limit: int = 10) -> list[bytes]:
    files = sorted(SCANS.glob("*.bin"))[:limit]
    if not files:
        raise FileNotFoundError(f"no KITTI scans in {SCANS}")
    return [f.read_bytes() for f in files]


class RobotFleet:
    """`robot_ids` publishing `scans` in turn at `rate_hz` each from one thread, over `session`, until `stop()`."""

    def __init__(self, session: Any, robot_ids: Sequence[str], scans: list[bytes], rate_hz: float = 10.0) -> None:
        import zenoh  # a native library: imported only where robots are needed

        self._publishers = [
            session.declare_publisher(f"robot/{rid}/lidar/points", congestion_control=zenoh.CongestionControl.DROP)
            for rid in robot_ids
        ]  # DROP, as a robot's sensor stream should: a late scan is worth nothing
        self._scans = scans
        self._period_s = 1.0 / rate_hz
        self._stop = threading.Event()
        self.sent = 0
        self._thread = threading.Thread(target=self._run, name="robots", daemon=True)

    def wait_matched(self, timeout_s: float = 10.0) -> None:
        """Until the service's stream subscriber matches every robot's publisher."""
        end = time.monotonic() + timeout_s
        while not all(p.matching_status.matching for p in self._publishers):
            if time.monotonic() > end:
                raise AssertionError("the service's stream subscriber did not match the robots' publishers")
            time.sleep(0.01)

    def start(self) -> RobotFleet:
        self.wait_matched()
        self._thread.start()
        return self

    def _run(self) -> None:
        t0 = time.monotonic()
        seq = 0
        while not self._stop.is_set():
            scan = self._scans[seq % len(self._scans)]
            for pub in self._publishers:
                pub.put(scan, attachment=json.dumps({"seq": seq, "stamp": time.time()}).encode())
            self.sent += len(self._publishers)
            seq += 1
            self._stop.wait(max(0.0, t0 + seq * self._period_s - time.monotonic()))

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=10)
        for pub in self._publishers:
            pub.undeclare()


def launch_chromium(playwright: Any) -> Any:
    """Headless Chromium from the system package (never a Playwright download), offline."""
    if CHROMIUM is None:
        raise RuntimeError("no chromium on PATH")
    return playwright.chromium.launch(
        executable_path=CHROMIUM, headless=True, args=["--no-sandbox", "--disable-gpu", OFFLINE]
    )


def skip_reason() -> str | None:
    """Why the browser tests cannot run here, or None."""
    if CHROMIUM is None:
        return "headless Chromium not installed (Debian: apt-get install chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "Playwright for Python not installed (pip install playwright; the browser is the system Chromium)"
    return None


def open_operator_page(browser: Any, url: str, key: str | None, viewport: tuple[int, int] = (900, 600)) -> Any:
    """A new page on /ui; with `key`, typed into the page's key field as an operator would."""
    page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
    page.goto(url + "/ui")
    if key is not None:
        page.fill("#key", key)
        page.click("#keyform button")
    return page


def robot_cards(page: Any) -> dict[str, dict[str, Any]]:
    """source -> {frames, seq, fields shown (model, rate, queue, ...)} for every robot card on the page."""
    return page.evaluate(
        """() => Object.fromEntries([...document.querySelectorAll('.robot')].map(el => [el.dataset.source, {
            frames: Number(el.dataset.frames), seq: Number(el.dataset.seq || 0),
            shown: Object.fromEntries([...el.querySelectorAll('[data-f]')].map(d => [d.dataset.f, d.textContent])),
        }]))"""
    )


def green_pixels(page: Any, canvas_selector: str) -> int:
    """Pixels of the canvas in the page's prediction colour."""
    return int(
        page.evaluate(
            f"""(sel) => {{
                const c = document.querySelector(sel), green = {GREEN_JS};
                const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                let n = 0;
                for (let i = 0; i < d.length; i += 4) if (green(d[i], d[i + 1], d[i + 2])) n++;
                return n;
            }}""",
            canvas_selector,
        )
    )
