"""What the smoothed sign rule costs a soft re-shade (issue 11, item 5), in one process: the
same compacted soft fragments shaded with their ``sign_width`` (the rule smoothed, as soft
mode does) and with it removed (the course's rule), forward and with the gradient in the
material and lights, interleaved, float32.

    python -m bench.sign_rule            # 200 rounds
    python -m bench.sign_rule --quick    # 50 rounds

The scene is the course's teapot (pot4.cam.p, Phong, 256 x 256) from ../shared, or the
built-in torus where it is absent. The ratio is the one to read: the two programs run side
by side, each first in every other round (``bench._common.timed_side_by_side``), so that the
machine's drift and the order fall on both alike.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

import diffgz
from bench._common import machine, parse_repeats, timed_side_by_side
from diffgz.data import teapot_or_torus


def main():
    rounds, _ = parse_repeats(__doc__, "50 rounds instead of 200", full=200, few=50)
    scene, name = teapot_or_torus(256, "normals")
    smoothed = diffgz.compact(diffgz.rasterize(scene, "soft"))
    rule = eqx.tree_at(lambda f: f.sign_width, smoothed, None, is_leaf=lambda x: x is None)

    def loss(p, fragments):
        shaded = eqx.tree_at(lambda s: (s.material, s.lights), scene, p)
        return jnp.sum(diffgz.shade(fragments, shaded) ** 2)

    p = (scene.material, scene.lights)
    grad = jax.jit(jax.grad(loss))
    calls = [
        (diffgz.shade, (smoothed, scene)),
        (diffgz.shade, (rule, scene)),
        (grad, (p, smoothed)),
        (grad, (p, rule)),
    ]
    (_, fs), (_, fr), (_, gs), (_, gr) = timed_side_by_side(calls, rounds, paired=True)
    print(f"soft re-shade, smoothed sign rule against the rule, float32, {machine()}")
    print(f"scene: {name}, 256x256, {smoothed.tri.shape[0]} rows; medians of {rounds} rounds")
    print(f"{'row':<24} {'smoothed ms':>12} {'rule ms':>9} {'ratio':>7}")
    print("-" * 55)
    for row, a, b in (("shade()", fs, fr), ("shade() + grad", gs, gr)):
        print(f"{row:<24} {a * 1e3:>12.3f} {b * 1e3:>9.3f} {a / b:>7.3f}")


if __name__ == "__main__":
    main()
