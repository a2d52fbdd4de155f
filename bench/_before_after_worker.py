"""One side of ``bench.before_after``, run as a script with PYTHONPATH the tree under test, so
that it imports that tree's diffgz. It uses only the public API and prints one JSON line:
{"diffgz": the package's path, "rows": [[label, first-call s, median warm s], ...]}.

    python bench/_before_after_worker.py SIZE REPEATS SIGMA GAMMA K [SCENE_FILE]
"""

from __future__ import annotations

import json
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import diffgz
from diffgz.scene import material


def shading(s):
    return (s.material, s.lights.color, s.ambient)


def with_shading(s, p):
    return eqx.tree_at(shading, s, p)


def rows(scene, soft):
    m = scene.material
    # material() leaves an all-zero Ks out (ks = None): the scene pays nothing for it.
    no_ks = eqx.tree_at(lambda s: s.material, scene, material(m.ka, m.kd, [0, 0, 0], m.spec))

    def hard(s):
        return diffgz.render(s)

    def soft_render(s):
        return diffgz.render(s, "soft", **soft)

    def soft_grad(s):
        return eqx.filter_grad(lambda p: jnp.sum(soft_render(with_shading(s, p)) ** 2))(shading(s))

    def reshade(f, s):
        return diffgz.shade(f, s)

    def reshade_grad(f, s):
        loss = lambda p: jnp.sum(diffgz.shade(f, with_shading(s, p)) ** 2)  # noqa: E731
        return eqx.filter_grad(loss)(shading(s))

    hard_f = diffgz.compact(diffgz.rasterize(scene))
    soft_f = diffgz.compact(diffgz.rasterize(scene, "soft", **soft))
    return [
        ("hard render()", hard, (scene,)),
        ("hard render(), no Ks", hard, (no_ks,)),
        ("soft render()", soft_render, (scene,)),
        ("soft render(), no Ks", soft_render, (no_ks,)),
        ("soft render + grad(material, lights)", soft_grad, (scene,)),
        ("re-shade fixed hard raster", reshade, (hard_f, scene)),
        ("re-shade fixed hard raster + grad", reshade_grad, (hard_f, scene)),
        ("re-shade fixed soft raster", reshade, (soft_f, scene)),
        ("re-shade fixed soft raster + grad", reshade_grad, (soft_f, scene)),
        ("re-shade fixed soft raster, no Ks", reshade, (soft_f, no_ks)),
        ("re-shade fixed soft raster + grad, no Ks", reshade_grad, (soft_f, no_ks)),
    ]


def timed(table, repeats):
    """[label, first-call s, median warm s] a row; the warm calls interleaved, one of each a
    round."""
    calls = [(eqx.filter_jit(fn), args) for _, fn, args in table]
    first, warm = [], [[] for _ in calls]
    for fn, args in calls:
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        first.append(time.perf_counter() - t0)
    for _ in range(repeats):
        for i, (fn, args) in enumerate(calls):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            warm[i].append(time.perf_counter() - t0)
    return [[label, f, float(np.median(w))] for (label, _, _), f, w in zip(table, first, warm)]


def main():
    size, repeats, sigma, gamma, K = sys.argv[1:6]
    scene_file = sys.argv[6] if len(sys.argv) > 6 else ""
    if scene_file:
        scene = diffgz.load_scene(scene_file)
    else:
        from diffgz.presets import default_scene

        scene = default_scene()
    scene = scene.replace(width=int(size), height=int(size))
    soft = dict(sigma=float(sigma), gamma=float(gamma), K=int(K))
    print(json.dumps({"diffgz": diffgz.__file__, "rows": timed(rows(scene, soft), int(repeats))}))


if __name__ == "__main__":
    main()
