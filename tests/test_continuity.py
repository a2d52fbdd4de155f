"""Soft mode is continuous where the K candidates a pixel keeps change (issue 11), on a stack
of tilted triangles with more layers than K, so that moving a vertex reorders the layers
along lines that sweep across pixels. Coordinates are screen pixels (0 to 20), depths 0.3
to 0.7; float64.

- Continuity: where two layers tie exactly, any step reorders them, and where they
  straddle the K kept it swaps which one is kept, at the point of evaluation itself. The
  change of the loss over [p - h, p + h] must then shrink with h (a jump J would stay J).
- Gradients: away from ties, autodiff must agree with central differences to 1e-2, 1e-3
  and 1e-4 at steps of 1e-4, 1e-5 and 1e-6 (a jump J shows as an error J / 2h).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffgz import raster
from diffgz.compose import compose

W = H = 20
LAYERS = 7
STEPS = ((1e-4, 1e-2), (1e-5, 1e-3), (1e-6, 1e-4))


def stacked_screen(seed, tie=False):
    """LAYERS triangles covering the middle of the image, each tilted in depth its own way,
    so that their depth order changes across the image (they intersect). tie: the last two
    are one triangle twice (with other colours), so that their keys tie everywhere."""
    rng = np.random.default_rng(seed)
    centre = np.array([W / 2, H / 2])
    screen = []
    for _ in range(LAYERS):
        angle = rng.uniform(0, 2 * np.pi) + np.array([0, 2, 4]) * np.pi / 3
        radius = rng.uniform(11, 14, 3)
        xy = centre + radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1)
        z = rng.uniform(0.3, 0.7, (3, 1))
        screen.append(np.concatenate([xy, z], -1))
    if tie:
        screen[-1] = screen[-2]
    return jnp.asarray(np.asarray(screen))


def loss_fn(K, seed):
    """sum(w * image) of the soft raster composed with one colour per triangle, and the
    number of pixels with more than K candidates."""
    rng = np.random.default_rng(seed + 100)
    colors = jnp.asarray(rng.uniform(0.1, 0.9, (LAYERS, 3)))
    weights = jnp.asarray(rng.normal(size=(H, W, 3)))
    background = jnp.asarray([0.2, 0.3, 0.4])

    def loss(screen):
        fragments = raster.rasterize_soft(screen, jnp.ones(LAYERS, bool), W, H, sigma=jnp.asarray(0.7),
                                          gamma=jnp.asarray(0.05), K=K)  # fmt: skip
        per_fragment = colors[jnp.minimum(fragments.tri, LAYERS - 1)]
        return jnp.sum(weights * compose(per_fragment, fragments, background)), fragments.truncated

    return jax.jit(loss)


def unit(shape, index=None, seed=None):
    v = np.zeros(shape)
    if index is None:
        v = np.random.default_rng(seed).normal(size=shape)
    else:
        v[index] = 1
    return jnp.asarray(v / np.linalg.norm(v))


@pytest.mark.parametrize("K", [1, 2, 4])
def test_soft_image_is_continuous_where_the_kept_candidates_change(K):
    with jax.enable_x64(True):
        screen = stacked_screen(0, tie=True)
        loss = loss_fn(K, 0)
        assert int(loss(screen)[1]) > W  # many pixels have more than K candidates
        # The repeated triangle's vertex depth, its x, and a random direction.
        for v in (unit(screen.shape, (LAYERS - 1, 0, 2)), unit(screen.shape, (LAYERS - 1, 2, 0)),
                  unit(screen.shape, seed=1)):  # fmt: skip
            change = {h: abs(float(loss(screen + h * v)[0] - loss(screen - h * v)[0])) for h in (1e-4, 1e-6, 1e-8)}
            assert change[1e-4] > 0
            # Continuous: O(h) (or less at a smooth point); a jump would stay the same size.
            assert change[1e-6] <= 0.03 * change[1e-4] and change[1e-8] <= 0.03 * change[1e-6], (K, change)


@pytest.mark.parametrize("K", [1, 2, 4])
def test_soft_gradient_matches_central_differences_on_crossing_layers(K):
    with jax.enable_x64(True):
        screen = stacked_screen(0)
        loss = loss_fn(K, 0)
        assert int(loss(screen)[1]) > W
        grad = jax.jit(jax.grad(lambda s: loss(s)[0]))(screen)
        # A vertex depth (it reorders layers), an x and a y coordinate, a random direction.
        for v in (unit(screen.shape, (2, 1, 2)), unit(screen.shape, (4, 0, 0)), unit(screen.shape, (5, 2, 1)),
                  unit(screen.shape, seed=1)):  # fmt: skip
            exact = float(jnp.sum(grad * v))
            for h, tol in STEPS:
                fd = float(loss(screen + h * v)[0] - loss(screen - h * v)[0]) / (2 * h)
                assert abs(fd - exact) <= tol * max(abs(exact), 1e-3 * float(jnp.linalg.norm(grad))), (
                    f"K={K}, h={h}: central difference {fd:.8g}, autodiff {exact:.8g}")
