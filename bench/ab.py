"""A/B of bench/pipeline.py and bench/stream.py: the parent commit (A) against HEAD (B).

A and B are checked out into temporary `git worktree`s (removed at the end); with
`--head worktree`, B is this working tree as it is, uncommitted edits included. This tree's
bench/*.py are copied over the checked-out ones, so the same measuring code runs over both
versions of server/. Each script runs as a subprocess of the same venv Python with its
working directory and PYTHONPATH at its own tree (PYTHONPATH comes before the venv's
editable install of this tree; `server.__file__` is printed from each tree to show it), and
with `--no-write`, so neither touches RESULTS.md. Runs alternate A B / B A over the rounds.
Per figure: the median over the rounds for A and B, the ratio new / old, and whether B is
within 10 % (a time more than 10 % longer, or a rate more than 10 % lower, is NOT met).

The figures go to bench/RESULTS.md, section "## A/B against the parent commit (bench/ab.py)".

    MUJOCO_GL=egl .venv/bin/python bench/ab.py [--base REV] [--head REV|worktree] [--rounds 3]
        [--seconds 15] [--no-write]
"""

from __future__ import annotations

import argparse
import datetime
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from results import machine, write_section  # noqa: E402  (bench/ is on sys.path)

ROOT = Path(__file__).resolve().parent.parent
SECTION = "## A/B against the parent commit (bench/ab.py)"
TOLERANCE = 0.10


@dataclass(frozen=True)
class Figure:
    """One headline figure: `higher_is_better` for rates, not for times."""

    script: str
    name: str
    unit: str
    higher_is_better: bool


FIGURES = [
    Figure("pipeline", "per-frame path, median", "ms", False),
    Figure("pipeline", "per-frame path, rate", "frames/s", True),
    Figure("stream", "one client, p50 latency", "ms", False),
    Figure("stream", "one client, p95 latency", "ms", False),
    Figure("stream", "with a stalled client, p50 latency", "ms", False),
    Figure("stream", "with a stalled client, p95 latency", "ms", False),
]


def git(*args: str, cwd: Path = ROOT) -> str:
    return subprocess.run(
        ["git", *args], cwd=cwd, capture_output=True, text=True, check=True
    ).stdout.strip()


def tree_env(tree: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(tree), *filter(None, [os.environ.get("PYTHONPATH")])])
    env.setdefault("MUJOCO_GL", "egl")
    env.setdefault("PYOPENGL_PLATFORM", "egl")
    return env


def server_file(tree: Path) -> str:
    """Which `server` package a subprocess in `tree` imports."""
    out = subprocess.run(
        [sys.executable, "-c", "import server; print(server.__file__)"],
        cwd=tree,
        env=tree_env(tree),
        capture_output=True,
        text=True,
        check=True,
    )
    return out.stdout.strip()


def parse_pipeline(out: str) -> list[float]:
    m = re.search(r"median ([\d.]+) ms per frame = ([\d.]+) frames/s", out)
    if m is None:
        raise SystemExit(f"bench/pipeline.py printed no headline:\n{out}")
    ms = float(m.group(1))
    return [ms, 1000.0 / ms]  # the rate from the unrounded time, not the printed integer


def parse_stream(out: str) -> list[float]:
    values = []
    for case in ("one client", "one client \\+ one stalled client"):
        m = re.search(rf"^\| {case} \| \d+ \| ([\d.]+) \| ([\d.]+) \|", out, re.M)
        if m is None:
            raise SystemExit(f"bench/stream.py printed no row for {case!r}:\n{out}")
        values += [float(m.group(1)), float(m.group(2))]
    return values


def run(script: str, tree: Path, seconds: float) -> list[float]:
    cmd = [sys.executable, f"bench/{script}.py", "--no-write"]
    if script == "stream":
        cmd += ["--seconds", str(seconds)]
    proc = subprocess.run(cmd, cwd=tree, env=tree_env(tree), capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(
            f"{' '.join(cmd)} in {tree} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
        )
    return parse_pipeline(proc.stdout) if script == "pipeline" else parse_stream(proc.stdout)


def verdict(fig: Figure, ratio: float) -> str:
    worse = ratio < 1.0 - TOLERANCE if fig.higher_is_better else ratio > 1.0 + TOLERANCE
    return "NOT met" if worse else "met"


def dirty(paths: list[str]) -> str:
    return git("status", "--porcelain", "--", *paths)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", default="HEAD~1", help="the old commit (A) [default: HEAD~1]")
    parser.add_argument(
        "--head", default="HEAD", help="the new commit (B), or `worktree` for this tree as it is"
    )
    parser.add_argument("--rounds", type=int, default=3, help="runs of each script per tree")
    parser.add_argument(
        "--seconds", type=float, default=15.0, help="bench/stream.py's time per case [s]"
    )
    parser.add_argument("--no-write", action="store_true", help="do not update bench/RESULTS.md")
    args = parser.parse_args()

    base = git("rev-parse", args.base)
    in_place = args.head == "worktree"
    head = git("rev-parse", "HEAD" if in_place else args.head)
    base_line, head_line = (
        git("log", "-1", "--format=%h %s", base),
        git("log", "-1", "--format=%h %s", head),
    )
    dirty_start = dirty(["server", "config", "tests/pipeline"])
    load_start = os.getloadavg()
    print(f"A (old): {base_line}")
    if in_place:
        print(
            f"B (new): this tree at {head_line}"
            + (f"; uncommitted changes:\n{dirty_start}" if dirty_start else "")
        )
    else:
        print(f"B (new): {head_line}")
    print(
        f"load average at the start: {load_start[0]:.2f} {load_start[1]:.2f} {load_start[2]:.2f}",
        flush=True,
    )

    tmp = Path(tempfile.mkdtemp(prefix="seagrasp-ab-"))
    trees = {"A": tmp / "base", "B": ROOT if in_place else tmp / "head"}
    added: list[Path] = []
    try:
        for label, rev in (("A", base), ("B", head)):
            if trees[label] == ROOT:
                continue
            git("worktree", "add", "--detach", str(trees[label]), rev)
            added.append(trees[label])
            # The same measuring code over both trees: this tree's bench/*.py over the checked-out ones.
            for script in (ROOT / "bench").glob("*.py"):
                shutil.copy2(script, trees[label] / "bench" / script.name)
        for label, tree in trees.items():
            found = server_file(tree)
            print(f"{label}: server imported from {found}")
            if not Path(found).resolve().is_relative_to(tree.resolve()):
                raise SystemExit(f"{label} imports server from {found}, not from {tree}")
        values: dict[str, dict[str, list[list[float]]]] = {
            "pipeline": {"A": [], "B": []},
            "stream": {"A": [], "B": []},
        }
        for r in range(args.rounds):
            order = ["A", "B"] if r % 2 == 0 else ["B", "A"]
            for script in ("pipeline", "stream"):
                for label in order:
                    got = run(script, trees[label], args.seconds)
                    values[script][label].append(got)
                    print(
                        f"round {r + 1} {script} {label}: " + ", ".join(f"{v:.2f}" for v in got),
                        flush=True,
                    )
    finally:
        for tree in added:
            subprocess.run(
                ["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, check=False
            )
        shutil.rmtree(tmp, ignore_errors=True)
    load_end = os.getloadavg()
    dirty_end = dirty(["server", "config", "tests/pipeline"])

    rows, verdicts = [], []
    index = {"pipeline": 0, "stream": 0}
    for fig in FIGURES:
        i = index[fig.script]
        index[fig.script] += 1
        a = statistics.median(v[i] for v in values[fig.script]["A"])
        b = statistics.median(v[i] for v in values[fig.script]["B"])
        ratio = b / a
        ok = verdict(fig, ratio)
        verdicts.append(ok)
        runs_a = " ".join(f"{v[i]:.2f}" for v in values[fig.script]["A"])
        runs_b = " ".join(f"{v[i]:.2f}" for v in values[fig.script]["B"])
        better = "higher" if fig.higher_is_better else "lower"
        rows.append(
            f"| bench/{fig.script}.py | {fig.name} [{fig.unit}] ({better} is better) | {a:.2f} ({runs_a}) "
            f"| {b:.2f} ({runs_b}) | {ratio:.3f} | {ok} |"
        )
    overall = "met" if all(v == "met" for v in verdicts) else "NOT met"
    lines = [
        SECTION,
        "",
        f"Machine: {machine()}, shared with other jobs: load average (1, 5, 15 min) "
        f"{load_start[0]:.2f} {load_start[1]:.2f} {load_start[2]:.2f} at the start, "
        f"{load_end[0]:.2f} {load_end[1]:.2f} {load_end[2]:.2f} at the end. Date: {datetime.date.today().isoformat()}.",
        f"A (old): `{base_line}`. B (new): `{head_line}`"
        + (
            (
                " (working tree, with uncommitted changes in server/, config/ or tests/pipeline/)"
                if dirty_start or dirty_end
                else " (working tree, clean in server/, config/ and tests/pipeline/)"
            )
            if in_place
            else " (checked out clean)"
        )
        + ".",
        f"The same bench scripts (this tree's) over both versions of server/, one venv, each run a subprocess "
        f"in its own tree; {args.rounds} rounds, A B then B A alternately; bench/stream.py {args.seconds:.0f} s per case. "
        "Figures: medians over the rounds (each round's value in brackets); ratio = B / A.",
        "",
        "| script | figure | A (old) | B (new) | B / A | within 10 % |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
        f"Goal, every figure within 10 % of the parent's (not worse by more): {overall}.",
    ]
    text = "\n".join(lines) + "\n"
    print()
    print(text)
    if not args.no_write:
        write_section(SECTION, text)
        print(f"written to {(ROOT / 'bench' / 'RESULTS.md').relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
