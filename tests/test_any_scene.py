"""The rasterizer under any transformation, on any scene, with no size argument: the peers'
1k sphere (triangles large on screen), one triangle covering a 2048 x 2048 image, and a
200k-triangle mesh. Each image under jit(value_and_grad) is the eager render, bit for bit."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffgz
from diffgz import raster
from diffgz.presets import application4_scene, sphere_scene, torus
from diffgz.pipeline import screen_space
from diffgz.scene import Mesh, make_scene


def _material_loss(scene, mode, target):
    """The issue's loss: MSE of the render against a target, as a function of Kd and Ks; the
    image comes back as aux."""

    def loss(kd, ks):
        image = diffgz.render(
            eqx.tree_at(lambda s: (s.material.kd, s.material.ks), scene, (kd, ks)), mode
        )
        return jnp.mean((image - target) ** 2), image

    return jax.jit(jax.value_and_grad(loss, argnums=(0, 1), has_aux=True))


def _check_jit_value_and_grad(scene, mode):
    target = diffgz.render(
        eqx.tree_at(lambda s: s.material.kd, scene, jnp.full(3, 0.5, scene.dtype)), mode
    )
    (value, image), (g_kd, g_ks) = _material_loss(scene, mode, target)(
        scene.material.kd, scene.material.ks
    )
    eager = np.asarray(diffgz.render(scene, mode))
    np.testing.assert_array_equal(np.asarray(image), eager)
    np.testing.assert_allclose(
        float(value), float(np.mean((eager - np.asarray(target)) ** 2)), rtol=1e-5
    )
    # Kd is 0.7 against a target of 0.5: the loss falls as Kd falls, and Ks moves it too.
    assert np.all(np.asarray(g_kd) > 0) and np.all(np.isfinite(np.asarray(g_ks)))
    return eager


@pytest.fixture(scope="module")
def sphere():
    return sphere_scene()  # 960 triangles, 256 x 256


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_peers_sphere_under_jit_value_and_grad(sphere, mode):
    """The issue's failing call: more pairs than the old guessed capacity (about 21 a triangle)."""
    screen, in_front = screen_space(sphere)
    assert int(raster.count_pairs(screen, in_front, 256, 256)) > 4 * 960 + 2 * 64 * 64
    image = _check_jit_value_and_grad(sphere, mode)
    covered = np.mean(np.any(image > 0, axis=-1))  # black background
    assert 0.56 < covered < 0.58  # PEERS.md: 57.2%


@pytest.mark.slow
def test_pairs_past_the_first_chunk_are_visited(sphere, pure_jax):
    """A chunk far smaller than the pair list: the loop with a traced trip count draws the
    same fragments as one straight-line step, under jit, grad and vmap."""
    ref = diffgz.rasterize(sphere)
    small = jax.jit(lambda s: diffgz.rasterize(s, chunk=1000))(sphere)
    np.testing.assert_array_equal(np.asarray(small.tri), np.asarray(ref.tri))
    np.testing.assert_array_equal(np.asarray(small.bary), np.asarray(ref.bary))
    soft = diffgz.rasterize(sphere, "soft", K=2)
    small = diffgz.rasterize(sphere, "soft", K=2, chunk=3000)
    np.testing.assert_array_equal(np.asarray(small.tri), np.asarray(soft.tri))
    np.testing.assert_array_equal(np.asarray(small.weight), np.asarray(soft.weight))
    assert int(small.truncated) == int(soft.truncated) > 0


def _one_big_triangle(size):
    f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    # A triangle far larger than the screen, in front of the default-like camera at -z.
    positions = f32([[[-50.0, -50.0, 0.0], [150.0, -50.0, 0.0], [-50.0, 150.0, 0.0]]])
    normals = jnp.broadcast_to(f32([0.0, 0.0, -1.0]), positions.shape)
    camera = dict(position=(0, 0, -10), lookat=(0, 0, 0), worldup=(0, 1, 0), fov=40.0)
    return make_scene(
        Mesh(positions, normals),
        camera=camera,
        lights=[((0.0, 0.0, -1.0), (0.8, 0.7, 0.6))],
        ambient=(0.2, 0.2, 0.2),
        material=dict(ka=[0.1] * 3, kd=[0.7] * 3, ks=[0.3] * 3, spec=8.0),
        width=size,
        height=size,
        interp="normals",
        background=(0, 0, 0),
    )


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_one_triangle_covering_a_2048_image(mode):
    scene = _one_big_triangle(2048)
    screen, in_front = screen_space(scene)
    pairs = int(raster.count_pairs(screen, in_front, 2048, 2048))
    assert pairs == 512 * 512 > raster.chunk_size(1, 2048, 2048)  # many loop steps
    image = _check_jit_value_and_grad(scene, mode)
    # Every pixel is the triangle's: one colour (a flat facing triangle, one light).
    assert np.all(image > 0.1)
    np.testing.assert_allclose(image, np.broadcast_to(image[1024, 1024], image.shape), atol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_200k_triangle_mesh_at_512(mode):
    positions, normals = torus(n_major=500, n_minor=200)  # 200,000 triangles
    mesh = Mesh(jnp.asarray(positions, jnp.float32), jnp.asarray(normals, jnp.float32))
    scene = application4_scene(mesh, 512, 512)
    image = _check_jit_value_and_grad(scene, mode)
    assert np.mean(np.any(image != image[0, 0], axis=-1)) > 0.1  # the torus is on screen


@pytest.mark.slow
def test_vmap_and_jacfwd_over_geometry_and_material():
    """vmap over cameras batches the loop's traced trip count; jacfwd (LM's Jacobians) runs
    forward mode through the discrete choice, which passes no tangent."""
    scene = sphere_scene(8, 16, width=48, height=48)
    positions = jnp.array([[0.0, 0.0, 3.0], [0.3, 0.2, 2.5]])

    def at(p, mode):
        return diffgz.render(eqx.tree_at(lambda s: s.camera.position, scene, p), mode)

    for mode in ("hard", "soft"):
        batch = jax.jit(jax.vmap(lambda p, m=mode: at(p, m)))(positions)
        for i in range(2):
            np.testing.assert_allclose(
                np.asarray(batch[i]), np.asarray(at(positions[i], mode)), atol=1e-6
            )
        assert not np.allclose(np.asarray(batch[0]), np.asarray(batch[1]))
        jac = jax.jacfwd(
            lambda kd, m=mode: diffgz.render(eqx.tree_at(lambda s: s.material.kd, scene, kd), m)
        )(scene.material.kd)
        assert jac.shape == (48, 48, 3, 3)
        # Channel c of the image depends on Kd[c] only.
        off = np.asarray(jac)[..., [0, 0, 1, 1, 2, 2], [1, 2, 0, 2, 0, 1]]
        assert np.all(off == 0) and np.any(np.asarray(jac)[..., 0, 0] > 0)


@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_a_scene_with_no_triangle_is_its_background(mode):
    scene = sphere_scene(4, 8, width=12, height=10)
    empty = scene.replace(mesh=Mesh(jnp.zeros((0, 3, 3)), jnp.zeros((0, 3, 3))))
    image = _check_jit_value_and_grad_zero(empty, mode)
    assert image.shape == (10, 12, 3) and np.all(image == 0)  # the sphere scene's black
    frags = diffgz.rasterize(empty, mode)
    assert frags.n_triangles == 0 and np.all(np.asarray(frags.background) == 1)
    np.testing.assert_array_equal(np.asarray(diffgz.shade(diffgz.compact(frags), empty)), image)


def _check_jit_value_and_grad_zero(scene, mode):
    (value, image), grads = _material_loss(scene, mode, 0.25)(scene.material.kd, scene.material.ks)
    assert float(value) == pytest.approx(0.0625)
    assert all(np.all(np.asarray(g) == 0) for g in grads)
    return np.asarray(image)
