"""The rows of the soft-mode cost table (``bench.render_soft``, ``bench.before_after``): each a
label, a function and its arguments. Only diffgz's public API, so that the rows also run
against an earlier checkout's diffgz (``bench/_before_after_worker.py``)."""

from __future__ import annotations

import importlib

import equinox as eqx
import jax
import jax.numpy as jnp

import diffgz


def shading_leaves(s):
    return (s.material, s.lights.color, s.ambient)


def with_shading(s, p):
    return eqx.tree_at(shading_leaves, s, p)


def cost_scene(scene_file: str, size: int, package=diffgz):
    """The scene the rows run on, at size x size: the scene file (the course's teapot), or
    the package's torus where scene_file is ""."""
    if scene_file:
        scene = package.load_scene(scene_file)
    else:
        scene = importlib.import_module(f"{package.__name__}.presets").default_scene()
    return scene.replace(width=size, height=size)


def cost_rows(scene, soft: dict, package=diffgz) -> list:
    """[(label, fn, args)]: hard and soft render(), with and without Ks, their gradients (in
    the shading inputs and in the vertices), and re-shading fixed hard and soft rasters
    listed by ``diffgz.compact``. soft: rasterize's sigma, gamma and K; package: the diffgz
    to run (``bench.before_after`` imports an earlier one under another name)."""
    diffgz = package
    m = scene.material
    # material() leaves an all-zero Ks out (ks = None): the scene pays nothing for it.
    material = importlib.import_module(f"{diffgz.__name__}.scene").material
    no_spec = eqx.tree_at(lambda s: s.material, scene, material(m.ka, m.kd, [0, 0, 0], m.spec))

    def hard_render(s):
        return diffgz.render(s)

    def soft_render(s):
        return diffgz.render(s, "soft", **soft)

    def grad_shading(render):
        def grad(s):
            loss = lambda p: jnp.sum(render(with_shading(s, p)) ** 2)  # noqa: E731
            return eqx.filter_grad(loss)(shading_leaves(s))

        return grad

    def grad_vertices(render):
        def grad(s):
            moved = lambda v: eqx.tree_at(lambda q: q.mesh.positions, s, v)  # noqa: E731
            loss = lambda v: jnp.sum(render(moved(v)) ** 2)  # noqa: E731
            return jax.grad(loss)(s.mesh.positions)

        return grad

    def reshade(f, s):
        return diffgz.shade(f, s)

    def reshade_grad(f, s):
        loss = lambda p: jnp.sum(diffgz.shade(f, with_shading(s, p)) ** 2)  # noqa: E731
        return eqx.filter_grad(loss)(shading_leaves(s))

    hard_frags = diffgz.compact(diffgz.rasterize(scene))
    soft_frags = diffgz.compact(diffgz.rasterize(scene, "soft", **soft))
    return [
        ("hard render()", hard_render, (scene,)),
        ("hard render(), no Ks", hard_render, (no_spec,)),
        ("soft render()", soft_render, (scene,)),
        ("soft render(), no Ks", soft_render, (no_spec,)),
        ("hard render + grad(material, lights)", grad_shading(hard_render), (scene,)),
        ("hard render + grad(vertices)", grad_vertices(hard_render), (scene,)),
        ("soft render + grad(material, lights)", grad_shading(soft_render), (scene,)),
        ("soft render + grad(vertices)", grad_vertices(soft_render), (scene,)),
        ("re-shade fixed hard raster", reshade, (hard_frags, scene)),
        ("re-shade fixed hard raster + grad", reshade_grad, (hard_frags, scene)),
        ("re-shade fixed soft raster", reshade, (soft_frags, scene)),
        ("re-shade fixed soft raster + grad", reshade_grad, (soft_frags, scene)),
        ("re-shade fixed soft raster, no Ks", reshade, (soft_frags, no_spec)),
        ("re-shade fixed soft raster + grad, no Ks", reshade_grad, (soft_frags, no_spec)),
    ]
