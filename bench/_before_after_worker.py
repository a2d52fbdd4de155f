"""One side of ``bench.before_after``, run as a script with PYTHONPATH the tree under test, so
that it imports that tree's diffgz. It uses only the public API and prints one JSON line:
{"diffgz": the package's path, "rows": [[label, first-call s, median warm s], ...]}.

    python bench/_before_after_worker.py SIZE REPEATS SIGMA GAMMA K [SCENE_FILE]
"""

from __future__ import annotations

import json
import sys

import equinox as eqx

import diffgz

# bench/ is the script's own folder (not the package: PYTHONPATH is the other checkout's)
from _common import timed_side_by_side
from _cost_rows import cost_rows, cost_scene


def main():
    size, repeats, sigma, gamma, K = sys.argv[1:6]
    scene_file = sys.argv[6] if len(sys.argv) > 6 else ""
    scene = cost_scene(scene_file, int(size))
    soft = dict(sigma=float(sigma), gamma=float(gamma), K=int(K))
    table = cost_rows(scene, soft)
    calls = [(eqx.filter_jit(fn), args) for _, fn, args in table]
    times = timed_side_by_side(calls, int(repeats))
    rows = [[label, first, warm] for (label, _, _), (first, warm) in zip(table, times)]
    print(json.dumps({"diffgz": diffgz.__file__, "rows": rows}))


if __name__ == "__main__":
    main()
