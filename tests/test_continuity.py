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

import diffgz
from diffgz import raster
from diffgz.compose import compose
from diffgz.lighting import lighting
from diffgz.presets import default_scene
from diffgz.raster.coverage import SIGN_WIDTH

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
        fragments = raster.rasterize_soft(
            screen,
            jnp.ones(LAYERS, bool),
            W,
            H,
            sigma=jnp.asarray(0.7),
            gamma=jnp.asarray(0.05),
            K=K,
        )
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
        for v in (
            unit(screen.shape, (LAYERS - 1, 0, 2)),
            unit(screen.shape, (LAYERS - 1, 2, 0)),
            unit(screen.shape, seed=1),
        ):
            change = {
                h: abs(float(loss(screen + h * v)[0] - loss(screen - h * v)[0]))
                for h in (1e-4, 1e-6, 1e-8)
            }
            assert change[1e-4] > 0
            # Continuous: O(h) (or less at a smooth point); a jump would stay the same size.
            assert change[1e-6] <= 0.03 * change[1e-4] and change[1e-8] <= 0.03 * change[1e-6], (
                K,
                change,
            )


def test_weights_change_at_a_bounded_rate_where_every_candidate_is_nearly_hidden():
    """A fan of six triangles around a vertex at the pixel (each covering about half of it,
    at depths within a few gammas): each one's occlusion by the others passes 1, so that
    every transmittance is 0 or nearly so. As one of them moves nearer, the weights must
    change at a rate bounded by the depth order's (about 1 / gamma), not by the inverse of
    the transmittances left (``coverage.FLOOR_BELOW``): the earlier floor of 1e-6 let the
    nearest take the pixel within 1e-5 of z' (a slope of 7e5), on the course's teapot a jump
    of 0.18 within 2e-7 of camera motion. Where all are hidden the pixel is split by
    coverage."""
    from diffgz.raster import coverage

    gamma = 0.01
    t = np.linspace(-2e-3, 2e-3, 4001)
    z_prime = np.array([0.5, 0.502, 0.499, 0.5015, 0.4985, 0.501])[:, None] + 0 * t
    z_prime[1] += t  # the one that moves
    D = np.array([0.45, 0.5, 0.48, 0.47, 0.5, 0.46])[:, None] + 0 * t
    with jax.enable_x64(True):
        w, background = coverage.aggregate(jnp.asarray(D), jnp.asarray(z_prime), gamma)
        w = np.asarray(w)
    slope = np.max(np.abs(np.diff(w, axis=1))) / (t[1] - t[0])
    assert 1 / gamma < slope <= 3 / gamma, slope  # it does change, at about the sigmoid's rate
    np.testing.assert_allclose(w.sum(0), 1, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(background), 0, atol=1e-12)
    # At the start every candidate is hidden (the floor alone): the pixel split by coverage.
    np.testing.assert_allclose(w[:, 0], D[:, 0] / D[:, 0].sum(), rtol=1e-12)
    # Moved nearer, it shows more, but the others still show: no candidate takes the pixel.
    assert w[1, -1] > w[1, 0] and np.all(w[:, -1] > 0.1)


@pytest.mark.slow
@pytest.mark.parametrize("K", [1, 2, 4])
def test_soft_gradient_matches_central_differences_on_crossing_layers(K):
    with jax.enable_x64(True):
        screen = stacked_screen(0)
        loss = loss_fn(K, 0)
        assert int(loss(screen)[1]) > W
        grad = jax.jit(jax.grad(lambda s: loss(s)[0]))(screen)
        # A vertex depth (it reorders layers), an x and a y coordinate, a random direction.
        for v in (
            unit(screen.shape, (2, 1, 2)),
            unit(screen.shape, (4, 0, 0)),
            unit(screen.shape, (5, 2, 1)),
            unit(screen.shape, seed=1),
        ):
            exact = float(jnp.sum(grad * v))
            for h, tol in STEPS:
                fd = float(loss(screen + h * v)[0] - loss(screen - h * v)[0]) / (2 * h)
                assert abs(fd - exact) <= tol * max(
                    abs(exact), 1e-3 * float(jnp.linalg.norm(grad))
                ), f"K={K}, h={h}: central difference {fd:.8g}, autodiff {exact:.8g}"


def _lit(N, L, sign_width=None, ks=0.5, spec=8.0):
    """Colour (..., 3) of unit normals N (..., 3) under one white light L, Kd 0.6, Ks ks."""
    one = jnp.ones(3)
    return lighting(
        N,
        0.1 * one,
        0.6 * one,
        ks * one,
        spec,
        jnp.asarray(L)[None],
        jnp.ones((1, 3)),
        one,
        sign_width,
    )


@pytest.mark.parametrize("sweep", ["N.E", "N.L"])
def test_smoothed_sign_rule_is_continuous_where_a_light_switches(sweep):
    """Soft shading (``sign_width``) across N.E = 0 (the light stays on the front, the normal
    turns away from the eye) and across N.L = 0 (the light sets; the highlight R.E is not 0
    there): the hard rule jumps, the smoothed one changes by O(step)."""
    with jax.enable_x64(True):
        theta = jnp.linspace(-0.3, 0.3, 6001)  # steps of 1e-4
        zero = jnp.zeros_like(theta)
        if sweep == "N.E":  # N.E = -N_z = -sin(theta); N.L = 0.6 cos(theta) - 0.8 sin(theta)
            N = jnp.stack([jnp.cos(theta), zero, jnp.sin(theta)], -1)
            colors = [_lit(N, (0.6, 0.0, -0.8), w) for w in (None, 0.05)]
        else:  # N.E = 0.8; N.L = sin(theta); R.E = 0.6 cos(theta) + 0.8 sin(theta), 0.6 at N.L = 0
            n = jnp.asarray([0.0, 0.6, -0.8])
            N = jnp.broadcast_to(n, (theta.shape[0], 3))
            L = jnp.cos(theta)[:, None] * jnp.asarray([0.0, 0.8, 0.6]) + jnp.sin(theta)[:, None] * n
            colors = [jax.vmap(lambda n, l: _lit(n, l, w, spec=1.0))(N, L) for w in (None, 0.05)]
        hard, soft = (np.abs(np.diff(np.asarray(c), axis=0)).max() for c in colors)
        assert hard > 0.1  # the rule's jump (what this test would see without the smoothing)
        # Lipschitz: d colour / d theta <= (Kd + Ks) * 1.5 / w + Kd + Ks * spec, about 30.
        assert soft <= 40 * 1e-4, soft


def test_a_thin_triangle_shades_at_a_rate_bounded_by_sigma():
    """A sliver 0.01 pixels thin at one end between vertex values +1 and -1 (the teapot's
    knob has such triangles between opposite normals), swept across the pixel (10, 10): its
    clipped barycentrics turn from one vertex to the other within its thickness (0.006
    pixels there), so the value interpolated at the pixel changes by 2 within about 0.01
    pixels of the sweep. Soft fragments shade thin triangles towards their centroid
    (``coverage.shading_barycentrics``): the value then changes at about 1 / sigma."""
    from diffgz.interpolate import interpolate
    from diffgz.raster import coverage

    values = jnp.asarray([[[1.0], [-1.0], [0.0]]])  # one value per vertex
    sigma = 0.5

    def sweep(blend):
        def value(dx):
            screen = jnp.asarray([[[6.0, 6.0, 0.5], [6.0, 6.01, 0.5], [16.0, 16.0, 0.5]]])
            screen = screen.at[..., 0].add(dx)
            f = raster.rasterize_soft(
                screen,
                jnp.ones(1, bool),
                W,
                H,
                sigma=jnp.asarray(sigma),
                gamma=jnp.asarray(0.01),
                K=1,
            )
            return interpolate(values, f)[10, 10, 0, 0], f.weight[10, 10, 0]

        original = coverage.shading_barycentrics
        if not blend:
            coverage.shading_barycentrics = lambda bary, tri, sigma: bary
        try:
            return jax.jit(jax.vmap(value))(dxs)
        finally:
            coverage.shading_barycentrics = original

    with jax.enable_x64(True):
        step = 1e-4
        dxs = jnp.arange(-200, 201) * step
        for blend, check in ((False, lambda r: r > 100), (True, lambda r: r <= 4 / sigma)):
            v, w = (np.asarray(a) for a in sweep(blend))
            assert np.all(w > 0.2)  # the sliver covers the pixel through the sweep
            rate = np.abs(np.diff(v)).max() / step
            assert check(rate), (blend, rate)


def test_smoothed_renormalisation_is_continuous_where_the_normal_passes_zero():
    """A Phong normal interpolated between nearly opposite vertex normals passes close to 0
    (the teapot's poles): n(t) = t u + delta v. N / |N| turns from -u through v to u within
    delta of t = 0, a spike of full height however small delta is (at delta = 0, a jump:
    no direction at all). Soft shading's renormalisation (``lighting.renormalize`` with a
    width) shortens n to 0 instead, so the colour changes by O(step / width); at |n| >= the
    width it is N / |N| bit for bit, and its gradient is finite at n = 0."""
    from diffgz.lighting import renormalize

    with jax.enable_x64(True):
        t = jnp.linspace(-0.3, 0.3, 6001)  # steps of 1e-4
        u, v = jnp.asarray([0.0, 0.6, -0.8]), jnp.asarray([0.8, 0.0, -0.6])
        n = t[:, None] * u + 1e-9 * v
        w = 0.05
        L = (0.6, 0.0, -0.8)

        def colour(n, width):
            N = jnp.stack(renormalize([n[..., 0], n[..., 1], n[..., 2]], width), -1)
            return _lit(N, L, w)  # the sign rule smoothed in both, so only the normal differs

        exact, smooth = (
            np.abs(np.diff(np.asarray(colour(n, width)), axis=0)).max() for width in (None, w)
        )
        assert exact > 0.1  # the spike (what this test would see without the smoothing)
        # Lipschitz: |dN/dn| <= 2 / w, so d colour / dt <= 2 |u| / w * (that of a unit normal, ~30).
        assert smooth <= 2 / w * 30 * 1e-4, smooth
        far = np.asarray(jnp.abs(t) > 1.001 * w)  # (at |n| = w both forms agree to rounding)
        smoothed, normalised = np.asarray(colour(n, w)), np.asarray(colour(n, None))
        np.testing.assert_array_equal(smoothed[far], normalised[far])
        np.testing.assert_allclose(np.asarray(colour(jnp.zeros((1, 3)), w)), 0.1)  # ambient only
        grad = jax.grad(lambda n: jnp.sum(colour(n, w)))(jnp.zeros((1, 3)))
        assert np.all(np.isfinite(np.asarray(grad)))


@pytest.mark.slow
def test_smoothed_sign_rule_is_the_rule_away_from_its_boundaries():
    """Where |N.L| and |N.E| are at least the width for every light, the smoothed rule is the
    rule bit for bit; at N.L = 0 or N.E = 0 exactly it gives 0 and finite gradients."""
    rng = np.random.default_rng(3)
    N = rng.normal(size=(4000, 3))
    N = jnp.asarray(N / np.linalg.norm(N, axis=-1, keepdims=True), jnp.float32)
    L = (0.0, 0.6, -0.8)
    w = 0.05
    NL, NE = np.asarray(N @ jnp.asarray(L, jnp.float32)), -np.asarray(N[:, 2])
    away = (np.abs(NL) >= w) & (np.abs(NE) >= w)
    assert 0.7 < away.mean() < 0.95  # both kinds of points are there
    rule, smoothed = np.asarray(_lit(N, L)), np.asarray(_lit(N, L, w))
    np.testing.assert_array_equal(smoothed[away], rule[away])
    assert np.abs(smoothed[~away] - rule[~away]).max() > 0.01
    on_boundaries = jnp.asarray([[1.0, 0.0, 0.0], [0.0, 0.8, 0.6]])  # N.E = 0; N.L = 0
    ambient_only = np.asarray(_lit(on_boundaries, L, w))
    np.testing.assert_allclose(ambient_only, 0.1, rtol=1e-6)
    grad = jax.grad(lambda n, w: jnp.sum(_lit(n, L, w)), argnums=(0, 1))(
        on_boundaries, jnp.float32(w)
    )
    assert all(np.all(np.isfinite(np.asarray(g))) for g in grad)


@pytest.mark.slow
def test_soft_fragments_carry_the_sign_width_in_gammas():
    scene = default_scene()
    soft = diffgz.rasterize(scene, "soft", gamma=0.02)
    assert soft.sign_width is not None and float(soft.sign_width) == pytest.approx(
        0.02 * SIGN_WIDTH
    )
    assert diffgz.rasterize(scene).sign_width is None  # hard: the rule as it is


def test_gradcheck_bench_marks_the_pixels_with_more_than_K_candidates():
    """bench.gradcheck_pot4 splits its error between the pixels holding more than K
    candidates (a runner-up, where the kept ones fade) and the rest: its mask counts
    what ``Fragments.truncated`` counts, and finds some where candidates crowd."""
    from bench.gradcheck_pot4 import crowded

    scene = default_scene(24, 24)
    mask = crowded(scene, 1, 0.5)
    fragments = diffgz.rasterize(scene, "soft", sigma=0.5, K=1)
    assert mask.shape == (24, 24) and mask.dtype == bool
    assert int(mask.sum()) == int(fragments.truncated) > 0
