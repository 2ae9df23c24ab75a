"""/docs and /redoc work with no internet: assets from the service itself, rendered in headless Chromium."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import httpx
import pytest
from svc_testlib import make_settings, serve

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# every host name resolves to nothing except the service's own loopback address: "no internet"
OFFLINE = "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1"
EXTERNAL = re.compile(r"""(?:src|href)\s*=\s*["']?(?:https?:)?//(?!127\.0\.0\.1|localhost)[^"'\s>]+""", re.I)
CSS_EXTERNAL = re.compile(r"""url\(\s*["']?(?:https?:)?//""", re.I)


def _assets(html: str) -> list[str]:
    return re.findall(r"""(?:src|href)\s*=\s*["']([^"']+)["']""", html)


def test_docs_pages_and_their_assets_are_served_locally(store: Path) -> None:
    with serve(make_settings(store)) as srv:
        for page in ("/docs", "/redoc"):
            r = httpx.get(srv.url + page, timeout=10)
            assert r.status_code == 200 and "text/html" in r.headers["content-type"]
            assert not EXTERNAL.findall(r.text), f"{page} references an external host: {EXTERNAL.findall(r.text)}"
            assets = [a for a in _assets(r.text) if a.startswith("/")]
            assert any(a.endswith(".js") for a in assets), f"{page} loads no script: {assets}"
            for a in assets:
                got = httpx.get(srv.url + a, timeout=10)
                assert got.status_code == 200 and len(got.content) > 1000, (page, a, got.status_code)
                if a.endswith(".css"):
                    assert not CSS_EXTERNAL.search(got.text), f"{a} pulls from an external host"
        assert "validatorUrl" in httpx.get(srv.url + "/docs").text  # no validator badge (validator.swagger.io)
        spec = httpx.get(srv.url + "/openapi.json").json()
        body = spec["paths"]["/v1/models/{name}/predict"]["post"]["requestBody"]
        assert "application/octet-stream" in body["content"] and "float32" in body["description"]


def _render(url: str, tmp_path: Path) -> str:
    """The page's DOM after its scripts ran, in headless Chromium with every external host unreachable."""
    cmd = [
        CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-extensions",
        f"--user-data-dir={tmp_path / 'profile'}", OFFLINE, "--virtual-time-budget=15000", "--dump-dom", url,
    ]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium not installed (Debian: apt-get install chromium)")
@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_docs_render_the_predict_operation_offline(store: Path, tmp_path: Path, page: str) -> None:
    with serve(make_settings(store)) as srv:
        dom = _render(srv.url + page, tmp_path)
    # the operation list comes from /openapi.json through the page's own scripts: rendered, not just served
    assert "Predict terrain (serving version)" in dom, dom[:3000]
    assert "application/octet-stream" in dom or page == "/docs"  # ReDoc shows the request body's type inline
