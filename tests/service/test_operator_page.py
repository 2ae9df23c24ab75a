"""The operator pages in a real browser: headless Chromium (Debian's package) driven by Playwright.

A real service (`python -m service`, API key set) and two robots publishing real KITTI scans at
10 Hz over Zenoh; /ui must list both robots, draw their predicted points (green pixels read from
the canvas), and keep updating. /ui/upload must draw the prediction of one dropped scan.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from operator_ui import (
    SCANS,
    RobotFleet,
    green_pixels,
    launch_chromium,
    load_scans,
    open_operator_page,
    robot_cards,
    skip_reason,
)
from service_proc import ServiceProcess
from svc_testlib import FIXTURE_MODEL, open_zenoh_client, write_version

KEY = "operator-page-test-key"
ROBOTS = ("r1", "r2")
pytestmark = [
    pytest.mark.timeout(180),
    pytest.mark.skipif(skip_reason() is not None, reason=skip_reason() or ""),
]


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceProcess]:
    tmp = tmp_path_factory.mktemp("operator_page")
    write_version(tmp / "model_store", 1)
    svc = ServiceProcess(tmp / "model_store", tmp / "service.log", timeout_s=60, TERRAIN_API_KEY=KEY)
    try:
        yield svc
    finally:
        svc.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch_chromium(p)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def robots(service: ServiceProcess) -> Iterator[RobotFleet]:
    session = open_zenoh_client(service.zenoh_endpoint, queryable_key=f"terrain/{FIXTURE_MODEL}/predict")
    fleet = RobotFleet(session, ROBOTS, load_scans(), rate_hz=10.0).start()
    try:
        yield fleet
    finally:
        fleet.stop()
        session.close()


def test_operator_page_shows_two_robots_streaming(service: ServiceProcess, browser: Any, robots: RobotFleet) -> None:
    page = browser.new_page()
    page.goto(service.url + "/ui")  # no key yet: the page loads, its event stream is refused and it says so
    page.wait_for_function("document.getElementById('status').textContent.includes('API key')", timeout=30_000)
    assert page.locator(".robot").count() == 0
    page.close()

    page = open_operator_page(browser, service.url, KEY)
    sources = [f"robot/{r}/lidar/points" for r in ROBOTS]
    try:
        page.wait_for_function(
            """(sources) => sources.every(s => {
                const el = document.querySelector(`.robot[data-source="${s}"]`);
                return el && Number(el.dataset.frames) >= 3;
            })""",
            arg=sources,
            timeout=60_000,
        )
    except Exception as exc:  # a timeout: say what the page, the robots and the service saw
        status = page.evaluate("document.getElementById('status').textContent")
        raise AssertionError(
            f"{exc}\npage status {status!r}, cards {robot_cards(page)}, scans sent {robots.sent}\n"
            f"service log:\n{service.log_tail()}"
        ) from exc
    first = robot_cards(page)
    assert set(first) == set(sources), first
    for source in sources:
        assert green_pixels(page, f'.robot[data-source="{source}"] canvas') > 0, f"{source}: no predicted points drawn"
        shown = first[source]["shown"]
        assert shown["model"] == f"{FIXTURE_MODEL} v1"
        assert shown["inference"].endswith(" ms") and shown["total"].endswith(" ms"), shown
        assert shown["baseline"] == "–", shown  # the fixture is not fused: no baseline stage
        assert float(shown["rate"].removesuffix(" Hz")) > 0, shown
    # it keeps updating: later frames of both robots arrive and are drawn
    page.wait_for_function(
        """(first) => Object.entries(first).every(([s, f]) =>
            Number(document.querySelector(`.robot[data-source="${s}"]`).dataset.seq) > f.seq + 3)""",
        arg={s: {"seq": first[s]["seq"]} for s in sources},
        timeout=60_000,
    )
    later = robot_cards(page)
    assert all(later[s]["frames"] > first[s]["frames"] for s in sources), (first, later)
    page.close()


def test_upload_page_draws_the_prediction_of_one_scan(service: ServiceProcess, browser: Any, tmp_path: Path) -> None:
    page = browser.new_page()
    # The view settings are held back until the key and the file are in: an operator who picks a file
    # while the page is still loading must get the prediction (the listeners once waited for /ui/view).
    held: list[Any] = []
    page.route("**/ui/view", held.append)
    page.goto(service.url + "/ui/upload")
    page.fill("#key", KEY)
    page.dispatch_event("#key", "change")
    page.set_input_files("#file", str(SCANS / "000000.bin"))
    page.wait_for_timeout(200)
    assert len(held) == 1, held
    held[0].continue_()
    try:
        page.wait_for_function("Number(document.getElementById('bev').dataset.predicted || 0) > 0", timeout=30_000)
    except Exception as exc:  # a timeout: say what the page and the service saw
        shown = page.inner_text("#result")
        raise AssertionError(f"{exc}\npage result {shown!r}\nservice log:\n{service.log_tail()}") from exc
    assert green_pixels(page, "#bev") > 0
    text = page.inner_text("#result")
    assert f"{FIXTURE_MODEL} v1" in text and "inference;dur=" in text, text

    page.fill("#key", "not-the-key-at-all")  # a wrong key: the page shows the service's error, not a drawing
    page.dispatch_event("#key", "change")
    page.set_input_files("#file", str(SCANS / "000001.bin"))
    page.wait_for_function("document.getElementById('result').className === 'bad'", timeout=30_000)
    assert "401 unauthorized" in page.inner_text("#result")
    page.close()
