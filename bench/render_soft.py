"""Soft-mode cost against the hard render, and the soft image's error against its run time.

    python -m bench.render_soft            # 256 and 512, float32
    python -m bench.render_soft --quick    # 256 only, fewer repeats
    python -m bench.render_soft --k-only   # only the table over K (compile and warm)

Every row is measured in this one run (median of the warm calls, compile excluded; the cost
table's rows interleaved, one call of each per round), on the teapot (pot4.cam.p, Phong)
from ../shared, or the built-in torus where it is absent.
Every row is one compiled program (``render`` is one already); "re-shade" rows shade a fixed
raster listed by ``diffgz.compact``. "peak MB" is XLA's memory analysis of the compiled
program: arguments + outputs + temporary buffers (the CPU has no allocator statistics).
"""

from __future__ import annotations

import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import diffgz
from bench._common import machine, parse_repeats, timed, timed_side_by_side
from bench._cost_rows import cost_rows, shading_leaves, with_shading
from diffgz.data import teapot_or_torus

SIGMA, GAMMA, K = 0.5, 0.01, 4


def peak_mb(fn, *args):
    dynamic, static = eqx.partition(args, eqx.is_array)
    compiled = jax.jit(lambda d: fn(*eqx.combine(d, static))).lower(dynamic).compile()
    m = compiled.memory_analysis()
    if m is None:
        return float("nan")
    total = m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes
    return total / 2**20


def cost_table(size, repeats):
    scene, name = teapot_or_torus(size, "normals")
    rows = cost_rows(scene, dict(sigma=SIGMA, gamma=GAMMA, K=K))
    calls = [(eqx.filter_jit(fn), args) for _, fn, args in rows]
    results = []
    for (label, fn, args), (compile_s, warm_s) in zip(rows, timed_side_by_side(calls, repeats)):
        results.append((label, compile_s, warm_s * 1e3, peak_mb(fn, *args)))
    return name, results


def error_table(repeats):
    """Soft-versus-hard error and time of render() over sigma (K = 4) and K (sigma = 0.5)."""
    scene, _ = teapot_or_torus(256, "normals")
    hard = np.asarray(diffgz.render(scene))
    rows = []
    for sigma, k in [(s, K) for s in (2.0, 1.0, 0.5, 0.2, 0.1, 0.03, 0.01)] + [
        (SIGMA, k) for k in (1, 2, 8)
    ]:

        def fn(s, sg=sigma, kk=k):
            return diffgz.render(s, "soft", sigma=sg, gamma=1e-4, K=kk)

        _, warm = timed(fn, scene, repeats=repeats)
        err = np.abs(np.asarray(fn(scene)) - hard)
        truncated = int(diffgz.rasterize(scene, "soft", sigma=sigma, gamma=1e-4, K=k).truncated)
        rows.append(
            (
                sigma,
                k,
                warm * 1e3,
                float(err.mean()),
                float(np.mean(err.max(-1) > 1 / 255)) * 100,
                truncated,
            )
        )
    return rows


def k_table(repeats):
    """First-call (compiling; the bench scripts leave the persistent cache off) and warm
    times of soft render() and of its material gradient over K at 256x256: up to
    coverage.UNROLLED_UP_TO the pairwise depth test is written out, above it is a loop."""
    scene, _ = teapot_or_torus(256, "normals")
    rows = []
    for k in (4, 16, 64):

        def fwd(s, kk=k):
            return diffgz.render(s, "soft", sigma=SIGMA, gamma=GAMMA, K=kk)

        def grad(s, kk=k):
            return eqx.filter_grad(lambda p: jnp.sum(fwd(with_shading(s, p)) ** 2))(
                shading_leaves(s)
            )

        (cf, wf), (cg, wg) = timed_side_by_side(
            [(eqx.filter_jit(fwd), (scene,)), (eqx.filter_jit(grad), (scene,))], repeats
        )
        truncated = int(diffgz.rasterize(scene, "soft", sigma=SIGMA, gamma=GAMMA, K=k).truncated)
        rows.append((k, cf, wf * 1e3, cg, wg * 1e3, peak_mb(grad, scene), truncated))
    return rows


def main():
    k_only = "--k-only" in sys.argv
    if k_only:
        sys.argv.remove("--k-only")
    repeats, quick = parse_repeats(__doc__, "256 only, 5 repeats")
    print(f"diffgz soft render, float32, {machine()}; soft: sigma {SIGMA} px, gamma {GAMMA}, K {K}")
    for size in () if k_only else (256,) if quick else (256, 512):
        name, results = cost_table(size, repeats)
        hard_ms = results[0][2]
        print(f"\n{name} at {size}x{size}")
        header = f"{'':<40} {'compile s':>9} {'warm ms':>9} {'x hard':>7} {'peak MB':>8}"
        print(header + "\n" + "-" * len(header))
        for label, c, w, mb in results:
            print(f"{label:<40} {c:>9.2f} {w:>9.2f} {w / hard_ms:>7.2f} {mb:>8.1f}")
    print(
        f"\nK at 256x256 (sigma {SIGMA}, gamma {GAMMA}): first call (compiling) and warm, render "
        "and its material gradient"
    )
    header = f"{'K':>3} {'fwd first s':>11} {'fwd ms':>8} {'grad first s':>12} {'grad ms':>8} {'grad peak MB':>12} {'px over K':>10}"
    print(header + "\n" + "-" * len(header))
    for k, cf, wf, cg, wg, mb, trunc in k_table(repeats):
        print(f"{k:>3} {cf:>11.2f} {wf:>8.2f} {cg:>12.2f} {wg:>8.2f} {mb:>12.1f} {trunc:>10}")
    if k_only:
        return
    print("\nsoft versus hard at 256x256 (gamma 1e-4): image error against run time")
    header = f"{'sigma px':>8} {'K':>3} {'render ms':>10} {'mean |err|':>11} {'% px > 1/255':>13} {'px over K':>10}"
    print(header + "\n" + "-" * len(header))
    for sigma, k, ms, mean, frac, trunc in error_table(repeats):
        print(f"{sigma:>8} {k:>3} {ms:>10.2f} {mean:>11.5f} {frac:>13.3f} {trunc:>10}")


if __name__ == "__main__":
    main()
