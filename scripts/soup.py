"""A "model soup": the element-wise mean of the weights of runs that fine-tuned the same initial network
with the same recipe and other seeds (Wortsman et al. 2022, "Model soups"). Fine-tunes from one starting
point tend to stay in one basin, so their mean is one network (no extra inference cost) that often
scores like their ensemble.

    .venv/bin/python scripts/soup.py runs/cv-v13-soup runs/cv-v13-int runs/cv-v13-int-seed1

For every checkpoint path (`fold0/ckpt_last.pt`, `inner2/fold1/ckpt_last.pt`, `final/ckpt_last.pt`, ...)
that every RUN holds, OUT gets one checkpoint at the same path whose floating-point weights and buffers are
the runs' mean (integer buffers, such as batch-norm step counts, are the first run's), with the first run's
configs and no optimizer state. OUT also gets the first run's cross-validation files (crossval.json, and
each inner folder's), so that the scoring scripts read its folds as the runs' own. Checkpoints whose
model configs differ are refused: their weights do not line up.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import torch


def soup_state(states: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The element-wise mean of state dicts with the same keys and shapes (integer tensors: the first's)."""
    keys = list(states[0])
    for s in states[1:]:
        if list(s) != keys or any(s[k].shape != states[0][k].shape for k in keys):
            raise ValueError("the checkpoints' weights differ in names or shapes: not one network")
    out = {}
    for k in keys:
        first = states[0][k]
        out[k] = torch.stack([s[k] for s in states]).mean(dim=0) if first.is_floating_point() else first.clone()
    return out


def soup_runs(out: Path, runs: list[Path]) -> list[Path]:
    """Write OUT's checkpoints (module docstring); returns their paths relative to OUT."""
    paths = sorted(p.relative_to(runs[0]) for p in runs[0].rglob("ckpt_last.pt"))
    common = [p for p in paths if all((r / p).is_file() for r in runs[1:])]
    if not common:
        raise SystemExit(f"no checkpoint path is in every run of {[str(r) for r in runs]}")
    for rel in common:
        ckpts = [torch.load(r / rel, map_location="cpu", weights_only=False) for r in runs]
        if any(c["model_config"] != ckpts[0]["model_config"] for c in ckpts[1:]):
            raise SystemExit(f"{rel}: the runs' model configs differ; a soup needs one architecture")
        soup = {k: v for k, v in ckpts[0].items() if k not in ("optimizer", "torch_rng")}
        soup["model"] = soup_state([c["model"] for c in ckpts])
        soup["soup_of"] = [str(r / rel) for r in runs]
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        torch.save(soup, out / rel)
    for cv in runs[0].rglob("crossval.json"):  # the folds' definitions, as the first run has them
        (out / cv.relative_to(runs[0])).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(cv, out / cv.relative_to(runs[0]))
    return common


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", type=Path)
    p.add_argument("runs", type=Path, nargs="+")
    args = p.parse_args(argv)
    if len(args.runs) < 2:
        p.error("a soup needs at least two runs")
    written = soup_runs(args.out, args.runs)
    print(f"wrote {len(written)} checkpoints under {args.out}: {', '.join(str(w) for w in written)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
