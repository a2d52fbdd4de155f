"""Timing helpers shared by the benchmarks (not part of the package)."""

from __future__ import annotations

import time

import jax
import numpy as np


def machine() -> str:
    """The machine and JAX (``diffgz.host.describe``) and whether diffgz keeps freed memory
    (``diffgz.memory``)."""
    import diffgz.pipeline  # noqa: F401  (its import applies the allocator setting)
    from diffgz.host import describe
    from diffgz.memory import freed_memory_kept

    malloc = "freed memory kept" if freed_memory_kept() else "the system's malloc settings"
    return f"{describe()}, {malloc}"


def timed(fn, *args, repeats=20):
    """(first-call seconds, median warm seconds over ``repeats`` calls) of fn(*args).

    The first call includes compilation. The machines are shared and noisy: compare rows
    measured in one run, and rerun for a second opinion.
    """
    return timed_side_by_side([(fn, args)], repeats)[0]


def timed_side_by_side(calls, repeats=20, paired=False):
    """[(first-call seconds, median warm seconds)] for calls [(fn, args)], the warm calls
    interleaved (one of each per round), so that the machine's drift over the run falls on
    every row alike and the ratios between rows are fair.

    Each round runs the calls in a new order (a fixed-seed shuffle): in a fixed order, a call
    is favoured or penalised by the one before it (caches, the allocator). paired: the calls
    are pairs to compare (0 with 1, 2 with 3, ...), run back to back, each first in every
    other round. HEAD against itself (``bench.before_after --in-process``, paired) gave 0.84
    to 1.14 over the rows in a fixed order, and 0.98 to 1.05 paired."""
    first = []
    for fn, args in calls:
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        first.append(time.perf_counter() - t0)
    times = [[] for _ in calls]
    rng = np.random.default_rng(0)
    for r in range(repeats):
        if paired:
            side = [(0, 1), (1, 0)][r % 2]
            order = [2 * p + k for p in rng.permutation(len(calls) // 2) for k in side]
        else:
            order = rng.permutation(len(calls))
        for i in order:
            fn, args = calls[i]
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            times[i].append(time.perf_counter() - t0)
    return [(f, float(np.median(t))) for f, t in zip(first, times)]


def parse_repeats(doc: str, quick_help: str, full: int = 20, few: int = 5) -> tuple[int, bool]:
    """(repeats, quick) from the command line: --quick for ``few`` rounds instead of ``full``."""
    import argparse

    parser = argparse.ArgumentParser(description=doc.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help=quick_help)
    quick = parser.parse_args().quick
    return (few if quick else full), quick
