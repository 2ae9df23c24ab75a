"""bench/code_at_rev.py loads a module as it was at a git revision beside today's, for the benchmarks that time
a change against the code before it (`--against REV`)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from bench.code_at_rev import module_at  # noqa: E402
from terrain_spec import baseline as today  # noqa: E402

in_git = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True).returncode == 0
pytestmark = pytest.mark.skipif(not in_git, reason="not a git checkout")


def test_a_module_at_head_is_a_separate_module_that_computes_the_same() -> None:
    then = module_at("HEAD", "terrain_spec/baseline.py")
    assert then is not today and then.__name__.startswith("baseline_at_HEAD")
    mask = np.random.default_rng(0).random((40, 50)) < 0.05
    np.testing.assert_array_equal(then._closing(mask, 3), today._closing(mask, 3))


def test_an_unknown_revision_is_an_error_that_names_it() -> None:
    with pytest.raises(subprocess.CalledProcessError) as err:
        module_at("no-such-revision", "terrain_spec/baseline.py")
    assert "no-such-revision" in " ".join(map(str, err.value.cmd))
