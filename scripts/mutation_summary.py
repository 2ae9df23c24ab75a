"""Summarise a mutmut run (scripts/mutation.sh) as Markdown: per module, mutants tested / killed / survived,
and the diff of every mutant that survived (docs/results/mutation.md is this output, committed).

    python scripts/mutation_summary.py RESULTS_TXT MUTANTS_DIR [PATTERN ...] > summary.md

RESULTS_TXT is `mutmut results --all true` ("    <mutant>: <status>" lines); MUTANTS_DIR is the folder
that holds mutmut's `mutants/` (the diffs are read with `mutmut show` there). Mutants outside the
run's scope are "not checked" and not counted; with PATTERNs (mutmut's fnmatch names), only the
mutants they match are.
"""

from __future__ import annotations

import os
import re
import sys
from collections import Counter, defaultdict
from fnmatch import fnmatch
from pathlib import Path

# statuses that count as caught: the tests failed, or the mutant hung (a timeout is a detected change)
KILLED = {"killed", "timeout"}
LINE = re.compile(r"^\s*(?P<name>\S+): (?P<status>.+)$")


def module_of(mutant: str) -> str:
    """`terrain.model.loss.x_nearest__mutmut_3` / `service.batcher.xǁBatcherǁsubmit__mutmut_1` -> the module."""
    return re.split(r"\.x[_ǁ]", mutant, maxsplit=1)[0]


def parse(results: str, patterns: list[str]) -> dict[str, str]:
    statuses = {}
    for line in results.splitlines():
        m = LINE.match(line)
        if m and m["status"] != "not checked" and (not patterns or any(fnmatch(m["name"], p) for p in patterns)):
            statuses[m["name"]] = m["status"]
    return statuses


def diff(mutant: str, workdir: Path) -> str:
    """`mutmut show <mutant>`'s changed lines, in-process (a subprocess per survivor costs a second each)."""
    from click.testing import CliRunner
    from mutmut.__main__ import cli

    cwd = os.getcwd()
    os.chdir(workdir)
    try:
        out = CliRunner().invoke(cli, ["show", mutant]).output
    finally:
        os.chdir(cwd)
    return "\n".join(line for line in out.splitlines() if line[:1] in "-+" and line[:3] not in ("---", "+++"))


def summarise(statuses: dict[str, str], workdir: Path) -> str:
    by_module: dict[str, Counter[str]] = defaultdict(Counter)
    for name, status in statuses.items():
        by_module[module_of(name)][status] += 1
    lines = ["| module | mutants | killed | survived | other |", "|---|---:|---:|---:|---:|"]
    total: Counter[str] = Counter()
    for module in sorted(by_module):
        c = by_module[module]
        total.update(c)
        killed, survived = sum(c[s] for s in KILLED), c["survived"]
        other = sum(c.values()) - killed - survived
        lines.append(f"| `{module}` | {sum(c.values())} | {killed} | {survived} | {other} |")
    n, killed = sum(total.values()), sum(total[s] for s in KILLED)
    lines.append(f"| **all** | {n} | {killed} | {total['survived']} | {n - killed - total['survived']} |")
    lines += [
        "",
        f"Killed: {killed} of {n} ({100 * killed / max(n, 1):.1f} %). Statuses: "
        + ", ".join(f"{s} {k}" for s, k in sorted(total.items()))
        + ".",
        "",
    ]
    survivors = sorted(name for name, status in statuses.items() if status not in KILLED)
    if survivors:
        lines += ["## Not killed", ""]
        for name in survivors:
            lines += [f"- `{name}` ({statuses[name]})", "", "```diff", diff(name, workdir), "```", ""]
    return "\n".join(lines)


def main() -> None:
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    print(summarise(parse(Path(sys.argv[1]).read_text(), sys.argv[3:]), Path(sys.argv[2])))


if __name__ == "__main__":
    main()
