"""Hard-mode render times: compile and warm (median of 20), float32.

    python bench/render_hard.py

"jit render" is the compiled rasterize + shade at a fixed pair capacity (what an inner loop
calls); "render()" is the eager entry point, which first counts the (triangle, tile) pairs
to size that capacity (two compiled calls and a host round trip).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import equinox as eqx  # noqa: E402

import diffgz  # noqa: E402
from _common import machine, teapot_scene, timed  # noqa: E402
from diffgz.render import resolve_capacity  # noqa: E402


def main():
    print(f"diffgz hard render, float32, {machine()}")
    rows = []
    for size in (256, 512, 1024):
        for interp in ("normals", "color", "flat"):
            scene, name = teapot_scene(interp, size)
            capacity = resolve_capacity(scene)
            jitted = eqx.filter_jit(lambda s, c=capacity: diffgz.render(s, capacity=c))
            compile_s, warm_s = timed(jitted, scene)
            _, eager_s = timed(diffgz.render, scene)
            rows.append((size, interp, capacity, compile_s, warm_s * 1e3, eager_s * 1e3))
    print(f"scene: {name}")
    header = f"{'size':>6} {'interp':>8} {'pairs cap':>9} {'compile s':>10} {'jit render ms':>14} {'render() ms':>12}"
    print(header)
    print("-" * len(header))
    for size, interp, cap, c, w, e in rows:
        print(f"{size:>6} {interp:>8} {cap:>9} {c:>10.2f} {w:>14.2f} {e:>12.2f}")


if __name__ == "__main__":
    main()
