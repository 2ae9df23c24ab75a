import json
import subprocess
import sys

import pytest

from terrain.data.cache import TargetCache
from terrain.data.cli import main


def test_synth_targets_show_end_to_end(tmp_path, capsys):
    data, cache, figs = tmp_path / "data", tmp_path / "cache", tmp_path / "figs"
    assert (
        main(
            [
                "synth",
                "--out",
                str(data),
                "--sequences",
                "1",
                "--frames",
                "1",
                "--seed",
                "3",
                "--reduced-lidar",
                "--kinds",
                "t_side",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["layouts"] == {"t_side": 1}
    assert main(["targets", "--root", str(data), "--out", str(cache), "--d-y", "1.5", "--traversable", "40,60"]) == 0
    c = TargetCache(cache)
    assert len(c) == 1 and c.params["d_y_m"] == 1.5 and c.params["traversable"] == [40, 60]
    assert main(["show", "--cache", str(cache), "--out-dir", str(figs), "--layouts"]) == 0
    for name in ("data_synthetic_00_000000.png", "data_synth_layouts.png"):
        assert (figs / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_console_entry_point_help():
    r = subprocess.run([sys.executable, "-m", "terrain.data.cli", "--help"], capture_output=True, text=True, check=True)
    assert "synth" in r.stdout and "targets" in r.stdout and "show" in r.stdout


def test_bad_traversable_list_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["targets", "--root", "x", "--out", "y", "--traversable", "road"])
    assert exc.value.code == 2
    assert "comma-separated integers" in capsys.readouterr().err
