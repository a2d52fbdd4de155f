"""Shading rules, the three interpolation modes, and jit / vmap / grad through the pipeline."""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffgz
from diffgz.images import ctoi
from diffgz.presets import default_scene
from diffgz.pipeline import image_normals
from diffgz.lighting import lighting

ONE = jnp.ones(3)


def _light(N, L, ks=0.0, kd=1.0, ka=0.0, spec=1.0):
    return np.asarray(
        lighting(
            jnp.asarray(N, jnp.float32),
            ka * ONE,
            kd * ONE,
            ks * ONE,
            spec,
            jnp.asarray([L], jnp.float32),
            jnp.ones((1, 3)),
            ONE,
        )
    )


def test_sign_rule():
    L = (0.0, 0.6, -0.8)
    # N.L > 0 and N.E > 0 (N.E = -Nz): lit, diffuse = N.L.
    np.testing.assert_allclose(_light((0, 0, -1), L), 0.8, rtol=1e-6)
    # both negative: the back side is lit with the flipped normal.
    np.testing.assert_allclose(_light((0, 0, 1), L), 0.8, rtol=1e-6)
    # signs differ: nothing.
    np.testing.assert_array_equal(_light((0, 0, -1), (0.0, 0.6, 0.8)), 0)  # N.L < 0 < N.E
    np.testing.assert_array_equal(_light((0, 0, 1), (0.0, 0.6, 0.8)), 0)  # N.E < 0 < N.L
    # exactly 0 on either side: nothing.
    np.testing.assert_array_equal(_light((0, 1, 0), (0, 0, -1)), 0)  # N.L = 0
    np.testing.assert_array_equal(_light((1, 0, 0), (1, 0, 0)), 0)  # N.E = 0


def test_specular_uses_unnormalised_L_and_clamped_RE():
    # R = 2 (N.L) N - L, R.E = L_z - 2 (N.L) N_z, here with |L| = 2 (not re-normalised).
    N, L = (0.0, 0.0, -1.0), (0.0, 0.0, -2.0)  # N.L = 2, R = (0, 0, -2), R.E = 2 -> 1
    np.testing.assert_allclose(_light(N, L, ks=1.0, kd=0.0, spec=5.0), 1.0)
    N = (0.0, -0.6, -0.8)
    L = (0.0, 0.6, -0.8)  # N.L = 0.28, R.E = -0.8 + 2 * 0.28 * 0.8 = -0.352 -> clamp 0
    np.testing.assert_allclose(_light(N, L, ks=1.0, kd=0.0, spec=1.0), 0.0, atol=1e-7)
    # C's powf(0, 0) = 1 where R.E clamps to 0 and s = 0.
    np.testing.assert_allclose(_light(N, L, ks=0.5, kd=0.0, spec=0.0), 0.5)


def test_colour_is_clamped_to_one():
    np.testing.assert_array_equal(_light((0, 0, -1), (0, 0, -1), kd=5.0), 1.0)


def _square():
    """Two triangles filling model [-1.5, 1.5]^2 with tilted vertex normals."""
    p = np.array([[-1.5, -1.5, 0], [1.5, -1.5, 0], [1.5, 1.5, 0], [-1.5, 1.5, 0]], np.float32)
    n = np.array([[-0.3, -0.2, -1], [0.4, -0.1, -1], [0.2, 0.5, -1], [-0.1, 0.3, -1]], np.float32)
    idx = [[0, 1, 2], [2, 3, 0]]
    return p[idx], n[idx]


@pytest.mark.slow
def test_flat_mode_uses_first_vertex_normal(triangle_scene):
    positions, normals = _square()
    scene = triangle_scene(positions, normals, interp="flat", width=24, height=24)
    frags = diffgz.rasterize(scene)
    image = np.asarray(diffgz.shade(frags, scene))
    N0 = image_normals(scene)[:, 0, :]
    m = scene.material
    expected = np.asarray(
        lighting(
            N0, m.ka, m.kd, m.ks, m.spec, scene.lights.direction, scene.lights.color, scene.ambient
        )
    )
    tri = np.asarray(frags.tri[..., 0])
    for t in range(2):
        pixels = image[tri == t]
        assert len(pixels) > 50
        # one colour
        np.testing.assert_array_equal(pixels, np.broadcast_to(pixels[0], pixels.shape))
        np.testing.assert_allclose(pixels[0], expected[t], atol=1e-6)
    assert np.abs(expected[0] - expected[1]).max() > 1e-2


def test_flat_mode_without_lights_uses_rgb_color(triangle_scene):
    positions, normals = _square()
    scene = triangle_scene(positions, normals, interp="flat", lights=False, width=24, height=24)
    colors = jnp.asarray([[0.9, 0.1, 0.2], [0.3, 0.8, 0.4]])
    scene = eqx.tree_at(lambda s: s.mesh.colors, scene, colors, is_leaf=lambda x: x is None)
    frags = diffgz.rasterize(scene)
    image = np.asarray(diffgz.shade(frags, scene))
    tri = np.asarray(frags.tri[..., 0])
    np.testing.assert_array_equal(image[tri == 1][0], np.asarray(colors[1]))


@pytest.mark.slow
def test_gouraud_interpolates_vertex_colours_and_phong_renormalises(triangle_scene):
    positions, normals = _square()
    gouraud = triangle_scene(positions, normals, interp="color", width=24, height=24)
    phong = triangle_scene(positions, normals, interp="normals", width=24, height=24)
    frags = diffgz.rasterize(gouraud)
    img_g = np.asarray(diffgz.shade(frags, gouraud))
    img_p = np.asarray(diffgz.shade(frags, phong))
    N = image_normals(gouraud)
    m, l = gouraud.material, gouraud.lights
    vertex_colors = lighting(N, m.ka, m.kd, m.ks, m.spec, l.direction, l.color, gouraud.ambient)
    bary = np.asarray(frags.bary[:, :, 0, :])
    tri = np.asarray(frags.tri[..., 0])
    inside = tri < 2
    expected_g = np.einsum("pv,pvc->pc", bary[inside], np.asarray(vertex_colors)[tri[inside]])
    np.testing.assert_allclose(img_g[inside], expected_g, atol=2e-6)
    n_interp = np.einsum("pv,pvc->pc", bary[inside], np.asarray(N)[tri[inside]])
    n_unit = n_interp / np.linalg.norm(n_interp, axis=-1, keepdims=True)
    expected_p = lighting(
        jnp.asarray(n_unit), m.ka, m.kd, m.ks, m.spec, l.direction, l.color, phong.ambient
    )
    np.testing.assert_allclose(img_p[inside], np.asarray(expected_p), atol=2e-6)
    assert np.abs(img_p[inside] - img_g[inside]).max() > 1e-3  # they do differ


def test_background_is_exact_in_the_display():
    scene = default_scene(32, 32)
    d = np.asarray(diffgz.display(diffgz.render(scene)))
    frags = diffgz.rasterize(scene)
    empty = np.asarray(frags.background) == 1
    assert empty.sum() > 0
    np.testing.assert_array_equal(d[empty], np.broadcast_to(scene.background, d[empty].shape))
    v = jnp.arange(4096)
    np.testing.assert_array_equal(np.asarray(ctoi(v / 4095.0)), np.asarray(v))


@pytest.mark.slow
def test_jit_vmap_grad_through_render_rasterize_shade():
    scene = default_scene(48, 48)
    eager = diffgz.render(scene)
    jitted = jax.jit(diffgz.render)(scene)
    # The same program, traced inside the caller's jit: the same image, bit for bit.
    np.testing.assert_array_equal(np.asarray(jitted), np.asarray(eager))
    frags = jax.jit(diffgz.rasterize)(scene)
    eager_frags = diffgz.rasterize(scene)
    for a, b in zip(jax.tree_util.tree_leaves(frags), jax.tree_util.tree_leaves(eager_frags)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_allclose(np.asarray(diffgz.shade(frags, scene)), np.asarray(eager), atol=1e-6)

    def with_kd(kd):
        return eqx.tree_at(lambda s: s.material.kd, scene, kd)

    kds = jnp.array([[0.2, 0.2, 0.2], [0.7, 0.5, 0.3]])
    batch = jax.vmap(lambda kd: diffgz.shade(frags, with_kd(kd)))(kds)
    assert batch.shape == (2, 48, 48, 3)
    np.testing.assert_allclose(
        np.asarray(batch[1]), np.asarray(diffgz.shade(frags, with_kd(kds[1]))), atol=1e-6
    )

    def loss(kd):
        return jnp.sum(diffgz.shade(frags, with_kd(kd)) ** 2)

    kd0 = jnp.array([0.4, 0.3, 0.2])
    g = jax.grad(loss)(kd0)
    assert np.all(np.isfinite(np.asarray(g))) and np.all(np.asarray(g) > 0)
    eps = 1e-2
    for c in range(3):
        e = jnp.zeros(3).at[c].set(eps)
        fd = (loss(kd0 + e) - loss(kd0 - e)) / (2 * eps)
        np.testing.assert_allclose(float(g[c]), float(fd), rtol=2e-3)
    # grad through rasterize + shade (render) too: the image depends on Kd only via shade.
    g_render = jax.grad(lambda kd: jnp.sum(diffgz.render(with_kd(kd)) ** 2))(kd0)
    np.testing.assert_allclose(np.asarray(g_render), np.asarray(g), rtol=1e-5)
    vm = jax.vmap(lambda kd: diffgz.render(with_kd(kd)))(kds)
    np.testing.assert_allclose(np.asarray(vm), np.asarray(batch), atol=1e-6)


@pytest.mark.slow
def test_float64_render_agrees_with_float32():
    with jax.enable_x64(True):
        scene64 = default_scene(40, 40, dtype=jnp.float64)
        img64 = np.asarray(diffgz.render(scene64))
        assert diffgz.render(scene64).dtype == jnp.float64
    img32 = np.asarray(diffgz.render(default_scene(40, 40)))
    assert np.mean(np.abs(img64 - img32) > 1e-3) < 0.01


@pytest.mark.slow
def test_listed_shading_at_every_size_is_dense_shading(monkeypatch):
    """shade lists the rows drawn at the first of LISTED_SIZES that holds them (lax.switch);
    scenes from a few pixels to a full screen take every branch, the dense one included, and
    each gives the image of shading every fragment. (32 x 32 is below LISTED_FROM, so the
    test lowers it; the choice is made when tracing.)"""
    import importlib

    from diffgz.presets import sphere_scene
    from diffgz.raster import count_rows

    render_module = importlib.import_module("diffgz.pipeline")
    monkeypatch.setattr(render_module, "LISTED_FROM", 0)
    jax.clear_caches()
    sphere = sphere_scene(8, 16, width=32, height=32)  # covers 57% of the image from z = 3
    wall = jnp.array(
        [
            [[-50.0, -50, -2], [50, -50, -2], [50, 50, -2]],
            [[-50, -50, -2], [50, 50, -2], [-50, 50, -2]],
        ]
    )

    def with_wall(scene, wall):
        return eqx.tree_at(
            lambda s: (s.mesh.positions, s.mesh.normals),
            scene,
            (
                jnp.concatenate([scene.mesh.positions, wall]),
                jnp.concatenate(
                    [scene.mesh.normals, jnp.broadcast_to(jnp.array([0.0, 0, 1]), wall.shape)]
                ),
            ),
        )

    # The three scenes have the same triangles' shapes, so that each mode's programs are
    # compiled once: the wall drawn behind the sphere, or moved behind the eye (not drawn).
    walled = with_wall(sphere, wall)
    sphere = with_wall(sphere, wall.at[..., 2].set(100.0))
    far = eqx.tree_at(lambda s: s.camera.position, sphere, jnp.array([0.0, 0.0, 40.0]))
    levels = set()
    for scene in (far, sphere, walled):
        for mode in ("hard", "soft"):
            frags = diffgz.rasterize(scene, mode)
            rows = int(count_rows(frags)) / (32 * 32)
            levels.add((mode, sum(rows > f for f in render_module.LISTED_SIZES)))
            dense = jax.jit(render_module._shade)(frags, scene)
            np.testing.assert_allclose(
                np.asarray(diffgz.shade(frags, scene)), np.asarray(dense), atol=1e-6
            )
    jax.clear_caches()  # the programs traced with listing below LISTED_FROM
    # Every branch is taken, the dense one (the last level) included. Hard rows are at most
    # H x W, so hard mode lists at the sizes below 1; soft mode (K = 4) at every size.
    listed = render_module.LISTED_SIZES
    for mode, n in (("hard", sum(f < 1 for f in listed)), ("soft", len(listed))):
        assert {level for m, level in levels if m == mode} == set(range(n + 1)), mode


@pytest.mark.slow
def test_listing_always_lists_below_listed_from_and_shades_the_same():
    """listing="always" lists an image smaller than LISTED_FROM (a lax.switch over the listed
    sizes in the program), with the image of the dense shading; other values are refused."""
    from diffgz.errors import DiffgzError
    from diffgz.pipeline import LISTED_FROM
    from diffgz.presets import sphere_scene

    scene = sphere_scene(8, 16, width=32, height=32)
    assert 32 * 32 < LISTED_FROM
    for mode in ("hard", "soft"):
        frags = diffgz.rasterize(scene, mode)
        auto = jax.make_jaxpr(lambda f: diffgz.shade(f, scene))(frags)
        always = jax.make_jaxpr(lambda f: diffgz.shade(f, scene, listing="always"))(frags)
        assert str(always).count("cond[") > str(auto).count("cond["), mode  # the switch
        dense = np.asarray(diffgz.render(scene, mode))
        listed = np.asarray(diffgz.render(scene, mode, listing="always"))
        assert np.any(dense > 0)
        np.testing.assert_allclose(listed, dense, atol=1e-6, err_msg=mode)
    for bad in ("never", None, True):
        with pytest.raises(DiffgzError, match="unknown listing"):
            diffgz.render(scene, listing=bad)
        with pytest.raises(DiffgzError, match="unknown listing"):
            diffgz.shade(diffgz.rasterize(scene), scene, listing=bad)


@pytest.mark.slow
def test_listed_shading_gradients_carry_no_other_branchs_residuals(monkeypatch):
    """Reverse mode through the listed shading's lax.switch gives the dense shading's
    gradient at both listed levels, forward mode agrees with it, and the gradient's forward
    pass keeps only the switch's inputs and each branch's listed rows and per-light terms
    (``raster.fragments.LISTED_ROWS``, ``lighting.LIGHT_TERMS``): every value a branch keeps
    is an output of the switch, which the other branches fill with zeros. Keeping them all,
    a 256 x 256 soft geometry gradient spent 40% of its time writing zeros (537 outputs)."""
    import importlib

    from diffgz.presets import sphere_scene
    from diffgz.raster import count_rows

    render_module = importlib.import_module("diffgz.pipeline")
    monkeypatch.setattr(render_module, "LISTED_FROM", 0)
    jax.clear_caches()
    near = sphere_scene(8, 16, width=32, height=32)
    far = eqx.tree_at(lambda s: s.camera.position, near, jnp.array([0.0, 0.0, 40.0]))
    weights = jnp.linspace(0.5, 1.5, 32 * 32 * 3).reshape(32, 32, 3)

    def loss(shade, bary, kd, frags, scene):
        frags = eqx.tree_at(lambda f: f.bary, frags, bary)
        scene = eqx.tree_at(lambda s: s.material.kd, scene, kd)
        return jnp.sum(weights * shade(frags, scene))

    def gradient(shade, frags, scene):
        return jax.grad(loss, argnums=(1, 2))(shade, frags.bary, scene.material.kd, frags, scene)

    @jax.jit
    def slope(frags, scene, tangents):
        at = functools.partial(loss, diffgz.shade, frags=frags, scene=scene)
        return jax.jvp(at, (frags.bary, scene.material.kd), tangents)[1]

    levels = set()
    for scene in (far, near):
        frags = diffgz.rasterize(scene, "soft")
        rows = int(count_rows(frags)) / (32 * 32)
        levels.add(sum(rows > f for f in render_module.LISTED_SIZES))
        listed = jax.jit(gradient, static_argnums=0)(diffgz.shade, frags, scene)
        dense = jax.jit(gradient, static_argnums=0)(render_module._shade, frags, scene)
        for a, b in zip(listed, dense):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)
        tangents = (jnp.linspace(-1, 1, frags.bary.size).reshape(frags.bary.shape), jnp.ones(3))
        along = sum(jnp.sum(g * t) for g, t in zip(listed, tangents))
        np.testing.assert_allclose(slope(frags, scene, tangents), along, rtol=1e-4)
        jaxpr = jax.make_jaxpr(gradient, static_argnums=0)(diffgz.shade, frags, scene)
        switches = [e for e in _equations(jaxpr.jaxpr) if e.primitive.name == "cond"]
        switches = [e for e in switches if len(e.params["branches"]) == 3]
        n_inputs = len(jax.tree_util.tree_leaves((frags, scene)))
        n_terms = 2 * scene.lights.direction.shape[0]  # diffuse and specular, one a light
        # The image, the inputs that the branches are recomputed from, and what the branches
        # keep (zeros in the others): the listed rows of both listed levels, and each of the
        # three branches' light terms, an array a term.
        assert max(len(e.outvars) for e in switches) <= 1 + n_inputs + 2 + 3 * n_terms
    jax.clear_caches()
    assert levels == {0, 1}  # the listed levels; the dense one is test_listed_shading's


def _equations(jaxpr):
    """Every equation of a jaxpr and of the jaxprs inside it."""
    for e in jaxpr.eqns:
        yield e
        for p in e.params.values():
            for sub in p if isinstance(p, (tuple, list)) else [p]:
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    yield from _equations(inner)


@pytest.mark.parametrize("mode, K", [("hard", 1), ("soft", 4), ("soft", 8)])
def test_gradients_pad_no_image_sized_array(mode, K):
    """A geometry gradient takes the candidates, colour channels, light terms and vertex
    columns apart with jnp.unstack and jnp.split, whose transposes stack or concatenate
    the cotangents. Indexing one slice at a time (a[k], a[..., c]) transposes to a copy of
    the whole array per slice, zero-padded, and a sum of them all: K (K - 1) of them in the
    pairwise depth test alone. At 96 x 96, K = 8, those sums took about two fifths of a
    camera gradient's time (profiled 2026-12-21). Traced only (nothing compiles): no pad in
    the gradient may produce an array with the image's (H, W) in its shape."""
    H, W = 12, 20
    scene = default_scene(W, H)

    def loss(positions):
        moved = eqx.tree_at(lambda s: s.mesh.positions, scene, positions)
        image = diffgz.render(moved, mode, **({"K": K} if mode == "soft" else {}))
        return jnp.sum(image * jnp.linspace(0.5, 1.5, image.size).reshape(image.shape))

    jaxpr = jax.make_jaxpr(jax.grad(loss))(scene.mesh.positions)
    pads = [e.outvars[0].aval.shape for e in _equations(jaxpr.jaxpr) if e.primitive.name == "pad"]
    image_sized = [s for s in pads if any(s[i : i + 2] == (H, W) for i in range(len(s) - 1))]
    assert pads and not image_sized, image_sized
