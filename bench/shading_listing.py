"""Listed against dense shading: compile and warm times of the render and of its gradient
in Kd, on the teapot (pot4.cam.p) at several sizes, float32, in one run.

    python -m bench.shading_listing [--quick]

``diffgz.pipeline.shade`` lists the rows drawn (a ``lax.switch`` over a few static sizes)
from ``LISTED_FROM`` pixels up and shades every fragment below; this prints what each
choice costs at each size, which is how that threshold was set.
"""

from __future__ import annotations

import time

import equinox as eqx
import jax
import jax.numpy as jnp

import diffgz
from bench._common import machine, parse_repeats, timed_side_by_side
from diffgz import pipeline
from diffgz.data import teapot_or_torus


def programs(scene, mode, listed: bool):
    """(forward, gradient in Kd) compiled with listing on or off, and their compile seconds."""
    pipeline.LISTED_FROM = 0 if listed else 1 << 62
    jax.clear_caches()

    def loss(kd):
        return jnp.sum(diffgz.render(eqx.tree_at(lambda s: s.material.kd, scene, kd), mode) ** 2)

    out = []
    for fn, arg in ((lambda s: diffgz.render(s, mode), scene), (jax.grad(loss), scene.material.kd)):
        t0 = time.perf_counter()
        compiled = jax.jit(fn).lower(arg).compile()
        out.append((compiled, arg, time.perf_counter() - t0))
    return out


def main():
    repeats, quick = parse_repeats(__doc__, "5 rounds, sizes 64 and 256 only")
    was = pipeline.LISTED_FROM
    print(f"listed against dense shading, float32, {machine()}; LISTED_FROM = {was} pixels")
    header = (f"{'size':>5} {'mode':>5} {'shading':>8} {'compile fwd s':>14} {'compile grad s':>15} "
              f"{'fwd ms':>8} {'grad ms':>8}")  # fmt: skip
    print(header)
    print("-" * len(header))
    for size in (64, 256) if quick else (64, 128, 256, 512):
        scene, name = teapot_or_torus(size, "normals")
        for mode in ("hard", "soft"):
            both = {kind: programs(scene, mode, kind == "listed") for kind in ("dense", "listed")}
            calls = [(c, (a,)) for kind in both for c, a, _ in both[kind]]
            warm = [w for _, w in timed_side_by_side(calls, repeats)]
            for i, (kind, progs) in enumerate(both.items()):
                (_, _, cf), (_, _, cg) = progs
                print(f"{size:>5} {mode:>5} {kind:>8} {cf:>14.2f} {cg:>15.2f} "
                      f"{warm[2 * i] * 1e3:>8.2f} {warm[2 * i + 1] * 1e3:>8.2f}", flush=True)  # fmt: skip
    pipeline.LISTED_FROM = was
    print(f"scene: {name}")


if __name__ == "__main__":
    main()
