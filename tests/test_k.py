"""K, the candidates a soft pixel keeps, is a size: up to coverage.UNROLLED_UP_TO the pairwise
depth test is written out, above it a loop (compile time constant in K, issue 11). Both
forms must give the same weights, and a large K the untruncated image."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffgz
from diffgz.raster import coverage
from diffgz.presets import default_scene


@pytest.mark.slow
def test_looped_occlusion_matches_unrolled():
    """K = 8, 11 and 12 both ways, float64, with coincident layers (z' ties) and empty slots
    (D = 0): an odd and an even K, whose last offset K / 2 meets each pair twice."""
    for K in (coverage.UNROLLED_UP_TO, coverage.UNROLLED_UP_TO + 3, coverage.UNROLLED_UP_TO + 4):
        _looped_matches_unrolled(K)


def _looped_matches_unrolled(K):
    with jax.enable_x64(True):
        rng = np.random.default_rng(K)
        D = rng.uniform(0, 1, (K, 5, 7))
        D[2, :2] = 0
        z = rng.uniform(0, 1, (K, 5, 7))
        z[5] = z[4]
        D, z, gamma = jnp.asarray(D), jnp.asarray(z), jnp.asarray(0.05)
        unrolled, looped = (
            coverage._occlusion_unrolled(D, z, gamma),
            coverage._occlusion_looped(D, z, gamma),
        )
        assert unrolled.shape == looped.shape == (K, 5, 7)
        np.testing.assert_allclose(looped, unrolled, rtol=1e-14, atol=1e-15)
        # The sum over the candidates: in order up to UNROLLED_UP_TO, by halves beyond.
        np.testing.assert_allclose(
            coverage._sum_over_candidates(D), np.sum(np.asarray(D), 0), rtol=1e-14
        )
        for occlusion in (coverage._occlusion_unrolled, coverage._occlusion_looped):
            assert (
                float(
                    jnp.max(
                        jnp.abs(occlusion(D, z, gamma)[4] - occlusion(D, z, gamma)[5])
                        - jnp.abs(D[4] - D[5])
                    )
                )
                <= 1e-12
            )

        def weigh(occlusion):
            return jax.grad(lambda D, z: jnp.sum(jnp.sin(occlusion(D, z, gamma))), argnums=(0, 1))(
                D, z
            )

        for a, b in zip(weigh(coverage._occlusion_looped), weigh(coverage._occlusion_unrolled)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-13)


@pytest.mark.slow
def test_large_K_gives_the_untruncated_image_and_gradient():
    """Where no pixel has more than 16 candidates, K = 16 (looped) and K = 40 give the same
    image and material gradient, and K = 8 (unrolled) truncates."""
    scene = default_scene(48, 48)

    def loss(kd, K):
        s = eqx.tree_at(lambda q: q.material.kd, scene, kd)
        return jnp.sum(diffgz.render(s, "soft", sigma=0.25, K=K) ** 2)

    counts = {
        K: int(diffgz.rasterize(scene, "soft", sigma=0.25, K=K).truncated) for K in (8, 16, 40)
    }
    assert counts[8] > 0 and counts[16] == counts[40] == 0, counts
    kd = scene.material.kd
    (v16, g16), (v40, g40) = (
        jax.jit(jax.value_and_grad(loss), static_argnums=1)(kd, K) for K in (16, 40)
    )
    np.testing.assert_allclose(v40, v16, rtol=1e-6)
    np.testing.assert_allclose(g40, g16, rtol=1e-5)
    image = diffgz.render(scene, "soft", sigma=0.25, K=40)
    assert image.shape == (48, 48, 3) and bool(jnp.all(jnp.isfinite(image)))


def test_compose_over_many_candidates_adds_in_order():
    """Above UNROLLED_UP_TO, compose adds the K terms in a loop: the same image as the terms
    added in order in float64, and the gradients of a weighted sum are the colours and the
    weights."""
    from diffgz.compose import compose
    from diffgz.raster import Fragments

    rng = np.random.default_rng(1)
    H, W, K = 3, 4, coverage.UNROLLED_UP_TO + 4
    weight = jnp.asarray(rng.uniform(0, 1 / K, (H, W, K)), jnp.float32)
    colors = jnp.asarray(rng.uniform(0, 1, (H, W, K, 3)), jnp.float32)
    bg_weight = 1 - jnp.sum(weight, -1)
    background = jnp.asarray([0.2, 0.3, 0.4], jnp.float32)

    def image(weight, colors):
        fragments = Fragments(
            tri=jnp.zeros((H, W, K), jnp.int32),
            weight=weight,
            bary=jnp.zeros((H, W, K, 3)),
            depth=jnp.zeros((H, W, K)),
            background=bg_weight,
            truncated=jnp.zeros((), jnp.int32),
            n_triangles=1,
        )
        return compose(colors, fragments, background)

    expected = np.asarray(bg_weight, np.float64)[..., None] * np.asarray(background, np.float64)
    expected = expected + np.einsum(
        "hwk,hwkc->hwc", np.asarray(weight, np.float64), np.asarray(colors, np.float64)
    )
    np.testing.assert_allclose(image(weight, colors), expected, rtol=1e-6)
    probe = jnp.asarray(rng.normal(size=(H, W, 3)), jnp.float32)
    dw, dc = jax.grad(lambda w, c: jnp.sum(probe * image(w, c)), argnums=(0, 1))(weight, colors)
    np.testing.assert_allclose(dw, jnp.einsum("hwkc,hwc->hwk", colors, probe), rtol=1e-5)
    np.testing.assert_allclose(dc, weight[..., None] * probe[:, :, None, :], rtol=1e-6)
