"""The render and re-shade costs of an earlier commit and of this tree, side by side in one run.

    python -m bench.before_after REV               # 256x256, 3 rounds of each side
    python -m bench.before_after REV --size 512 --rounds 5
    python -m bench.before_after REV --in-process  # both in one process, 100 rounds

REV is checked out in a temporary git worktree. Each round runs one process for REV and one
for this tree, alternately, so that the machine's drift over the run falls on both sides
alike; each process times every row (first call, then the median of warm calls interleaved
one of each per round) and the table gives, per row, the median over the rounds. Only the
public API is used (``render``, ``rasterize``, ``compact``, ``shade``), so that any commit
since the raster package can be compared. The persistent compilation cache is off: the
first-call column is a compile. The scene is the course's teapot (pot4.cam.p, Phong) from
../shared, or the built-in torus where it is absent. Prints the table; exit 1 where the
worktree cannot be made.

On the 2-core machine the same code varies by up to 1.8 times from one process to the next
(an A/A run, HEAD against itself, 2026-12-18: hard render() 0.90 to 1.81 ms at 32x32): read
the ranges, and take a ratio within them as no change.

--in-process runs both sides in this process instead, their calls interleaved one of each
per round in a new order each round, so that the machine's state and the order fall on
both alike: REV's diffgz is copied out of
git (``git archive``) and imported as ``diffgz_before`` (its absolute imports and its CPU
kernels' FFI names renamed to match). That needs REV's kernels to be FFI targets (since
the raster package's kernels, 2026-12-16); the compile column is then each side's first
call in this process.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import io
import json
import os
import re
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
WORKER = Path(__file__).with_name("_before_after_worker.py")  # run from this tree for both sides
SIGMA, GAMMA, K = 0.5, 0.01, 4


def _scene_file() -> str:
    from diffgz.data import shared_dir

    shared = shared_dir()
    return str(shared / "scenes" / "pot4.cam.p.json") if shared is not None else ""


def _run(tree: Path, args, scene_file: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree), "DIFFGZ_CACHE": "0"}
    numbers = (args.size, args.repeats, SIGMA, GAMMA, K)
    argv = [sys.executable, str(WORKER), *map(str, numbers), scene_file]
    run = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=tree)
    if run.returncode != 0:
        raise SystemExit(f"before_after: the run in {tree} failed:\n{run.stderr[-3000:]}")
    out = json.loads(run.stdout.strip().splitlines()[-1])
    if not Path(out["diffgz"]).resolve().is_relative_to(tree.resolve()):
        raise SystemExit(f"before_after: {tree} imported diffgz from {out['diffgz']}")
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("rev", help="the earlier commit (any git revision)")
    parser.add_argument("--size", type=int, default=256, help="image width and height (256)")
    parser.add_argument("--rounds", type=int, default=3, help="processes of each side (3)")
    parser.add_argument(
        "--repeats",
        type=int,
        help="warm calls a row a process (20; with --in-process, rounds: 100)",
    )
    parser.add_argument(
        "--in-process",
        action="store_true",
        help="both sides in this process, their calls interleaved",
    )
    args = parser.parse_args(argv)
    args.repeats = args.repeats or (100 if args.in_process else 20)
    git = functools.partial(subprocess.run, cwd=ROOT, capture_output=True, text=True)
    head = git(["git", "rev-parse", "--short", "HEAD"]).stdout.strip()
    scene_file = _scene_file()
    if args.in_process:
        return _in_process(args, head, scene_file)
    with tempfile.TemporaryDirectory() as tmp:
        before = Path(tmp) / "before"
        made = git(["git", "worktree", "add", "--detach", str(before), args.rev])
        if made.returncode != 0:
            print(
                f"before_after: cannot check out {args.rev}: {made.stderr.strip()}", file=sys.stderr
            )
            return 1
        try:
            runs = {"before": [], "after": []}
            for r in range(args.rounds):
                for side, tree in (("before", before), ("after", ROOT)):
                    print(f"round {r + 1} of {args.rounds}: {side}", file=sys.stderr, flush=True)
                    runs[side].append(_run(tree, args, scene_file)["rows"])
        finally:
            git(["git", "worktree", "remove", "--force", str(before)])
    _table(args, head, scene_file, runs)
    return 0


BEFORE = "diffgz_before"  # the name REV's diffgz is imported under (--in-process)


def _importable_copy(rev: str, where: Path) -> str:
    """REV's diffgz copied out of git into ``where`` as the package BEFORE, its absolute
    imports and its FFI target names renamed, so that it loads beside this tree's diffgz.
    Returns an error message, or "" where it worked."""
    made = subprocess.run(["git", "archive", rev, "diffgz"], cwd=ROOT, capture_output=True)
    if made.returncode != 0:
        return f"cannot read {rev}: {made.stderr.decode(errors='replace').strip()}"
    with tarfile.open(fileobj=io.BytesIO(made.stdout)) as archive:
        archive.extractall(where, filter="data")
    package = where / BEFORE
    (where / "diffgz").rename(package)
    for path in package.rglob("*.py"):
        text = path.read_text()
        text = re.sub(r"\b(from|import) diffgz\b", rf"\1 {BEFORE}", text)
        text = re.sub(r"""(f?["'])diffgz_""", rf"\1{BEFORE}_", text)  # the FFI targets
        path.write_text(text)
    return ""


def _in_process(args, head, scene_file) -> int:
    import equinox as eqx

    import diffgz
    from bench._common import timed_side_by_side
    from bench._cost_rows import cost_rows, cost_scene

    with tempfile.TemporaryDirectory() as tmp:
        failed = _importable_copy(args.rev, Path(tmp))
        if failed:
            print(f"before_after: {failed}", file=sys.stderr)
            return 1
        sys.path.insert(0, tmp)
        try:
            before = importlib.import_module(BEFORE)
            tables = {}
            for side, package in (("before", before), ("after", diffgz)):
                scene = cost_scene(scene_file, args.size, package)
                tables[side] = cost_rows(scene, dict(sigma=SIGMA, gamma=GAMMA, K=K), package)
        finally:
            sys.path.remove(tmp)
        pairs = zip(tables["before"], tables["after"])
        calls = [(eqx.filter_jit(fn), a) for pair in pairs for _, fn, a in pair]
        times = timed_side_by_side(calls, args.repeats, paired=True)
    print(
        f"{_heading(args, head, scene_file)}; one process, medians of {args.repeats} rounds, "
        "the two sides' calls interleaved in a new order each round"
    )
    header = f"{'':<41} {'before ms':>9} {'after ms':>9} {'after/before':>12} {'first call s':>13}"
    print(header + "\n" + "-" * len(header))
    for i, (label, _, _) in enumerate(tables["after"]):
        (fb, b), (fa, a) = times[2 * i], times[2 * i + 1]
        print(f"{label:<41} {b * 1e3:>9.2f} {a * 1e3:>9.2f} {a / b:>12.2f} "
              f"{fb:>6.1f},{fa:>6.1f}")  # fmt: skip
    return 0


def _heading(args, head, scene_file) -> str:
    """What both tables say first: the two sides, the scene and the machine."""
    from bench._common import machine

    name = Path(scene_file).stem if scene_file else "torus"
    return (
        f"before: {args.rev}, after: {head} (this tree, uncommitted changes included); "
        f"{name} at {args.size}x{args.size}, float32, soft sigma {SIGMA} px, gamma {GAMMA}, "
        f"K {K}; {machine()}"
    )


def _table(args, head, scene_file, runs):
    """Per row: the median over the rounds of each side's warm ms, with the rounds' range, the
    ratio of the medians, and each side's median first call (a compile)."""
    print(
        f"{_heading(args, head, scene_file)}; medians over {args.rounds} alternating processes "
        f"a side, each the median of {args.repeats} warm calls"
    )
    header = (f"{'':<41} {'before ms':>9} {'(range)':>13} {'after ms':>9} {'(range)':>13} "
              f"{'after/before':>12} {'compile s':>11}")  # fmt: skip
    print(header + "\n" + "-" * len(header))
    for i, label in enumerate(row[0] for row in runs["after"][0]):
        warm = {side: np.array([run[i][2] for run in runs[side]]) * 1e3 for side in runs}
        first = {side: np.median([run[i][1] for run in runs[side]]) for side in runs}
        b, a = (np.median(warm[side]) for side in ("before", "after"))
        spread = {side: f"({warm[side].min():.2f}-{warm[side].max():.2f})" for side in runs}
        print(f"{label:<41} {b:>9.2f} {spread['before']:>13} {a:>9.2f} {spread['after']:>13} "
              f"{a / b:>12.2f} {first['before']:>5.1f},{first['after']:>5.1f}")  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
