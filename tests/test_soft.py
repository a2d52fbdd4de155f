"""Soft mode: gradients against finite differences (float64), convergence to the hard image,
finite values everywhere, and the hard/soft split of rasterize and shade."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffgz
from diffgz.presets import default_scene
from diffgz.scene import Material, Mesh, make_scene

TEAPOTS = ["pot4.cam.p", "pot4.cam.g", "pot4.p", "pot4.g"]


def small_scene(dtype):
    """Four triangles under a perspective camera: two overlapping at different depths, and a
    pair sharing an edge; Phong, two lights, a model matrix."""
    p = np.array(
        [
            [[-1.2, -1.0, 0.2], [1.1, -0.8, 0.0], [-0.1, 1.2, 0.1]],
            [[-0.4, -0.3, -0.6], [0.9, 0.2, -0.5], [0.1, 0.9, -0.7]],
            [[0.3, -1.3, 0.4], [1.4, -1.2, 0.5], [1.3, 0.0, 0.3]],
            [[0.3, -1.3, 0.4], [1.3, 0.0, 0.3], [0.5, -0.2, 0.6]],
        ]
    )
    n = np.array(
        [
            [[-0.2, -0.1, -1.0], [0.3, -0.2, -1.0], [0.0, 0.4, -1.0]],
            [[0.1, 0.1, -1.0], [0.4, 0.0, -1.0], [-0.3, 0.2, -1.0]],
            [[0.0, -0.3, -1.0], [0.2, -0.2, -1.0], [0.1, 0.3, -1.0]],
            [[0.0, -0.3, -1.0], [0.1, 0.3, -1.0], [-0.2, 0.1, -1.0]],
        ]
    )
    f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    c, s = np.cos(0.3), np.sin(0.3)
    rot = [[c, 0, s, 0.1], [0, 1, 0, -0.1], [-s, 0, c, 0.2], [0, 0, 0, 1]]
    return make_scene(
        Mesh(f(p), f(n)),
        camera=dict(position=(0.4, 0.3, -6.0), lookat=(0, 0, 0), worldup=(0.05, 1, 0), fov=38.0),
        lights=[((0.3, 0.4, -0.8), (0.6, 0.5, 0.4)), ((-0.6, 0.1, -0.7), (0.2, 0.3, 0.5))],
        ambient=(0.2, 0.25, 0.3),
        material=dict(ka=(0.1, 0.15, 0.2), kd=(0.5, 0.4, 0.3), ks=(0.3, 0.2, 0.25), spec=6.0),
        matrices=[rot],
        width=24,
        height=24,
        interp="normals",
        background=(1000, 1500, 2000),
    )


PARAMETERS = {
    "ka": lambda s: s.material.ka,
    "kd": lambda s: s.material.kd,
    "ks": lambda s: s.material.ks,
    "spec": lambda s: s.material.spec,
    "light colour": lambda s: s.lights.color,
    "light direction": lambda s: s.lights.direction,
    "ambient": lambda s: s.ambient,
    "camera position": lambda s: s.camera.position,
    "fov": lambda s: s.camera.fov,
    "matrix entry": lambda s: s.matrices,
    "vertex positions": lambda s: s.mesh.positions,
}


@pytest.fixture(scope="module")
def float64_loss():
    """sum(w * soft image) of small_scene in float64 as a function of every parameter in
    PARAMETERS at once: one forward program and one gradient, shared by the checks below."""
    with jax.enable_x64(True):
        scene = small_scene(jnp.float64)
        pixel_weights = jnp.asarray(np.random.default_rng(7).normal(size=(24, 24, 3)))
        kw = dict(sigma=1.5, gamma=0.05, K=4)  # K = T: nothing truncated
        names = sorted(PARAMETERS)

        @jax.jit
        def loss(xs):
            s = eqx.tree_at(
                lambda s: [PARAMETERS[n](s) for n in names], scene, [xs[n] for n in names]
            )
            return jnp.sum(pixel_weights * diffgz.render(s, "soft", **kw))

        x0 = {n: PARAMETERS[n](scene) for n in names}
        return loss, x0, jax.jit(jax.grad(loss))(x0)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PARAMETERS))
def test_gradient_matches_central_differences_float64(name, float64_loss):
    loss, x_all, grad_all = float64_loss
    with jax.enable_x64(True):
        rng = np.random.default_rng(7)
        rng.normal(size=(24, 24, 3))  # the pixel weights' draw (float64_loss), then the directions'
        x0 = x_all[name]

        def loss_at(x):
            return loss({**x_all, name: x})

        grad = np.asarray(grad_all[name])
        assert np.all(np.isfinite(grad)) and np.any(grad != 0)
        directions = [np.eye(x0.size)[i].reshape(x0.shape) for i in range(min(x0.size, 6))]
        if name == "matrix entry":
            directions = [np.zeros((1, 4, 4))]
            directions[0][0, 0, 2] = 1.0
        if name == "vertex positions":
            directions = [rng.normal(size=x0.shape) for _ in range(3)]
        h = 1e-6
        for v in directions:
            fd = (loss_at(x0 + h * v) - loss_at(x0 - h * v)) / (2 * h)
            analytic = float(np.sum(grad * v))
            rel = abs(analytic - float(fd)) / max(abs(float(fd)), 1e-6)
            assert rel <= 1e-4, f"{name}: analytic {analytic}, central difference {float(fd)}"


def _bad_fraction(soft, hard):
    return float(np.mean(np.abs(np.asarray(soft) - np.asarray(hard)).max(-1) > 1 / 255))


@pytest.mark.slow
@pytest.mark.parametrize("name", TEAPOTS)
def test_soft_converges_to_hard_on_the_teapot(name, course):
    scene = diffgz.load_scene(course.scenes / f"{name}.json")
    hard = diffgz.render(scene)
    frags = diffgz.rasterize(scene, "soft", sigma=0.01, gamma=1e-4)
    soft = diffgz.shade(frags, scene)
    assert _bad_fraction(soft, hard) <= 0.001
    assert np.all(np.isfinite(np.asarray(soft)))


@pytest.mark.slow
def test_soft_error_decreases_monotonically_over_sigma(course):
    scene = diffgz.load_scene(course.scenes / "pot4.cam.p.json")
    hard = np.asarray(diffgz.render(scene))
    errors, fractions = [], []
    for sigma in [2.0, 1.0, 0.5, 0.2, 0.1, 0.05, 0.02, 0.01]:
        soft = np.asarray(diffgz.render(scene, "soft", sigma=sigma, gamma=1e-4))
        errors.append(float(np.mean(np.abs(soft - hard))))
        fractions.append(_bad_fraction(soft, hard))
    assert all(a > b for a, b in zip(errors, errors[1:])), errors
    assert all(a >= b for a, b in zip(fractions, fractions[1:])), fractions
    assert errors[-1] < errors[0] / 50


SCENES = ["default", "small", "pot4.cam.p", "pot4.g", "tri.cam.g"]  # the last three: the course's


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENES)
def test_images_and_gradients_are_finite(name, request):
    """One program a scene (each mode's image comes out of its gradient), one test a scene,
    so that the test processes share them out: the built-in torus at 48 px, a small float32
    scene, and the course's scenes at 64 px (skipped where the course's data are absent)."""
    if name == "default":
        scene = default_scene(48, 48)
    elif name == "small":
        scene = small_scene(jnp.float32)
    else:
        course = request.getfixturevalue("course")
        scene = diffgz.load_scene(course.scenes / f"{name}.json").replace(width=64, height=64)

    def loss(s, mode):
        image = diffgz.render(s, mode)
        return jnp.sum(image**2), image

    @eqx.filter_jit
    def both(scene):
        return {mode: eqx.filter_grad(loss, has_aux=True)(scene, mode) for mode in ("hard", "soft")}

    for mode, (grads, image) in both(scene).items():
        assert image.shape == (scene.height, scene.width, 3), mode
        assert np.all(np.isfinite(np.asarray(image))), mode
        for leaf in jax.tree_util.tree_leaves(grads):
            assert np.all(np.isfinite(np.asarray(leaf))), mode


@pytest.mark.slow
def test_rasterize_once_reshade_many():
    scene = default_scene(40, 40)
    frags = diffgz.rasterize(scene, "soft", sigma=0.5, gamma=0.01)
    assert frags.tri.shape == (40, 40, 4) and frags.weight.shape == (40, 40, 4)
    np.testing.assert_allclose(np.asarray(frags.weight.sum(-1) + frags.background), 1, atol=1e-5)
    np.testing.assert_allclose(
        np.asarray(diffgz.shade(frags, scene)),
        np.asarray(diffgz.render(scene, "soft", sigma=0.5, gamma=0.01)),
        atol=1e-6,
    )
    kds = jnp.array([[0.2, 0.3, 0.4], [0.8, 0.7, 0.6], [0.5, 0.5, 0.5]])
    batch = jax.jit(
        jax.vmap(lambda kd: diffgz.shade(frags, eqx.tree_at(lambda s: s.material.kd, scene, kd)))
    )(kds)
    assert batch.shape == (3, 40, 40, 3)
    assert not np.allclose(np.asarray(batch[0]), np.asarray(batch[1]))


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_compact_fragments_shade_as_dense(mode):
    # equal to float32 rounding: compact and dense rows compile to differently vectorised pow
    scene = default_scene(48, 48)
    dense = diffgz.rasterize(scene, mode)
    assert dense.layout == "dense" and dense.pixel is None and dense.tri.shape[:2] == (48, 48)
    listed = diffgz.compact(dense)  # hard: one row per pixel drawn; soft: per occupied slot
    assert listed.layout == ("slots" if mode == "soft" else "rows") and listed.pixel is not None
    assert listed.image_shape == (48, 48)
    if mode == "hard":
        used = int(np.sum(np.asarray(dense.background) < 1))
    else:
        used = int(np.sum(np.asarray(dense.weight) > 0))
        assert used < 48 * 48 * 4
    assert used <= listed.tri.shape[0] < 2 * max(used, 256)
    np.testing.assert_allclose(
        np.asarray(diffgz.shade(listed, scene)), np.asarray(diffgz.shade(dense, scene)), atol=1e-5
    )
    assert diffgz.compact(listed) is listed
    sized = jax.jit(lambda f: diffgz.compact(f, size=listed.tri.shape[0]))(dense)
    np.testing.assert_array_equal(np.asarray(sized.pixel), np.asarray(listed.pixel))
    with pytest.raises(ValueError, match="under jit needs a static size"):
        jax.jit(diffgz.compact)(dense)
    with pytest.raises(Exception, match="compact.size=8"):
        jax.block_until_ready(diffgz.compact(dense, size=8))


@pytest.mark.slow
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_vmap_over_cameras_and_lights(dtype):
    with jax.enable_x64(dtype == "float64"):
        _vmap_over_cameras_and_lights(jnp.dtype(dtype))


def _vmap_over_cameras_and_lights(dtype):
    scene = default_scene(32, 32, dtype=dtype)
    positions = jnp.array([[13.2, -8.7, -14.8], [12.0, -9.5, -15.5]], dtype)

    def at_camera(p):
        return diffgz.render(eqx.tree_at(lambda s: s.camera.position, scene, p), "soft")

    batch = jax.vmap(at_camera)(positions)
    # The batched program rounds differently; in float32 the weights amplify that by up to
    # 1 / gamma (and the fade of candidates near the K kept by up to 1.5 / coverage.FADE).
    atol = 1e-4 if dtype == jnp.float32 else 1e-11
    for i in range(2):
        np.testing.assert_allclose(
            np.asarray(batch[i]), np.asarray(at_camera(positions[i])), atol=atol
        )
    colors = jnp.stack([scene.lights.color, 0.5 * scene.lights.color])
    lit = jax.vmap(lambda c: diffgz.render(eqx.tree_at(lambda s: s.lights.color, scene, c)))(colors)
    assert lit.shape == (2, 32, 32, 3) and float(lit[0].sum()) > float(lit[1].sum())


def test_no_specular_term_is_left_out():
    from diffgz.scene import material

    m = material([0.1] * 3, [0.5] * 3, [0, 0, 0], 32.0)
    assert m.ks is None
    scene = default_scene(32, 32)
    without = eqx.tree_at(lambda s: s.material, scene, m)
    with_zero = eqx.tree_at(lambda s: s.material, scene, Material(m.ka, m.kd, jnp.zeros(3), m.spec))
    np.testing.assert_allclose(
        np.asarray(diffgz.render(without)), np.asarray(diffgz.render(with_zero)), atol=1e-7
    )
    frags = diffgz.rasterize(scene)
    hlo = jax.jit(diffgz.shade).lower(frags, without).as_text()
    # The power is exp(s log b) (safe.safe_pow); nothing else in shading takes a log.
    assert "stablehlo.log" not in hlo and "stablehlo.exponential" not in hlo and "power" not in hlo
    assert "stablehlo.log" in jax.jit(diffgz.shade).lower(frags, with_zero).as_text()


def test_soft_argument_errors():
    scene = default_scene(16, 16)
    with pytest.raises(diffgz.DiffgzError, match="sigma must be positive"):
        diffgz.rasterize(scene, "soft", sigma=0.0)
    with pytest.raises(
        diffgz.DiffgzError, match="K .candidates per pixel. must be a positive integer"
    ):
        diffgz.rasterize(scene, "soft", K=0)
    with pytest.raises(diffgz.DiffgzError, match="unknown mode 'fuzzy'"):
        diffgz.rasterize(scene, "fuzzy")


def _reach_counts(scene, reach):
    """Per pixel, the triangles whose soft coverage reaches its centre (d > -reach), from the
    screen-space triangles in float64: the point-to-triangle distance written out."""
    from diffgz.pipeline import screen_space

    screen = np.asarray(screen_space(scene)[0], np.float64)
    py, px = np.mgrid[0 : scene.height, 0 : scene.width].astype(np.float64)
    d = []
    for tri in screen:
        a, b, c = tri[:, :2]
        area = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1])
        signs, dist = [], []
        for u, v in ((b, c), (c, a), (a, b)):
            e = v - u
            signs.append(np.sign(area) * (e[0] * (py - u[1]) - e[1] * (px - u[0])) > 0)
            t = np.clip(((px - u[0]) * e[0] + (py - u[1]) * e[1]) / (e @ e), 0, 1)
            dist.append(np.hypot(px - u[0] - t * e[0], py - u[1] - t * e[1]))
        m = np.min(dist, axis=0)
        d.append(np.where(np.all(signs, axis=0), m, -m))
    return np.stack(d, axis=-1) + reach  # > 0 where the triangle reaches


@pytest.mark.slow
def test_truncated_counts_the_pixels_with_more_than_K_candidates():
    scene = small_scene(jnp.float32)
    sigma = 1.5
    margin = _reach_counts(scene, sigma)
    assert np.min(np.abs(margin)) > 1e-3  # no pixel centre on the reach itself
    reaching = margin > 0
    counts = reaching.sum(-1)
    assert counts.max() >= 3  # the test needs pixels with 2 and 3 candidates
    for K in (1, 2, 3, 4):
        f = diffgz.rasterize(scene, "soft", sigma=sigma, K=K)
        assert int(f.truncated) == int(np.sum(counts > K)), K
        kept = np.asarray(f.tri) < 4
        np.testing.assert_array_equal(kept.sum(-1), np.minimum(counts, K))
        if K == 4:  # nothing dropped: each pixel keeps exactly the triangles that reach it
            for t in range(4):
                np.testing.assert_array_equal(
                    np.any(np.asarray(f.tri) == t, axis=-1), reaching[..., t]
                )
