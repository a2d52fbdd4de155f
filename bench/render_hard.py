"""Hard-mode render times: compile and warm (median of 20), float32.

    python -m bench.render_hard

"render()" is one compiled program (rasterize + shade) for any scene; "pairs" is the number
of (triangle, tile) pairs it visits and "chunk" the static number it visits per loop step.
"""

from __future__ import annotations

import diffgz
from bench._common import machine, timed
from diffgz.data import teapot_or_torus
from diffgz.raster import chunk_size, count_pairs
from diffgz.pipeline import screen_space


def main():
    print(f"diffgz hard render, float32, {machine()}")
    rows = []
    for size in (256, 512, 1024):
        for interp in ("normals", "color", "flat"):
            scene, name = teapot_or_torus(size, interp)
            pairs = int(count_pairs(*screen_space(scene), size, size))
            chunk = chunk_size(scene.mesh.positions.shape[0], size, size)
            compile_s, warm_s = timed(diffgz.render, scene)
            rows.append((size, interp, pairs, chunk, compile_s, warm_s * 1e3))
    print(f"scene: {name}")
    header = (
        f"{'size':>6} {'interp':>8} {'pairs':>8} {'chunk':>7} {'compile s':>10} {'render() ms':>12}"
    )
    print(header)
    print("-" * len(header))
    for size, interp, pairs, chunk, c, w in rows:
        print(f"{size:>6} {interp:>8} {pairs:>8} {chunk:>7} {c:>10.2f} {w:>12.2f}")


if __name__ == "__main__":
    main()
