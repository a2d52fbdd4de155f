"""The stability suite (diffgz.gradcheck, run by python -m fitting stability): every row is
a test, and the behaviour at each discontinuity that the docstrings describe is asserted
here."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffgz
from diffgz import gradcheck
from diffgz.gradcheck import SIZE, TOLERANCE, Suite, build_scene, cases, passes
from fitting import stability

CASES = {c.name: c for c in cases()}


@pytest.fixture(scope="module")
def suite():
    return Suite()  # each run enables x64 for itself only


def rows_of(suite, name):
    case = CASES[name]
    with jax.enable_x64(True):
        return [
            suite.run(case, mode, dtype)
            for mode in case.modes
            for dtype in (jnp.float32, jnp.float64)
        ]


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CASES))
def test_stability_row(suite, name):
    """Finite image and gradients in both precisions and modes; where smooth, the gradient
    within 1e-4 (float64) and 1e-2 (float32) of float64 central differences."""
    for row in rows_of(suite, name):
        assert row.forward_finite and row.gradient_finite, gradcheck.format_row(row)
        assert row.error is None or row.error <= TOLERANCE[row.dtype], gradcheck.format_row(row)
        assert passes(row)


def test_the_suite_covers_the_issue():
    names = " ".join(CASES)
    for s in ("0", "1", "32", "1000", "10000"):
        assert f"spec s = {s}" in CASES
    for part in (
        "R.E = 1",
        "R.E = 0",
        "N.L = +1e-7",
        "N.L = -1e-7",
        "N.L = 0",
        "N.E = 0",
        "zero-length normals",
        "near-zero normals",
        "opposite",
        "zero area",
        "coincident vertices",
        "sliver",
        "sub-pixel",
        "pixel centre",
        "z-fighting",
        "behind the eye",
        "straddling",
        "huge",
        "tiny",
        "FOV 1 ",
        "FOV 179",
        "sigma = 0.0001",
        "sigma = 10",
        "gamma = 1e-06",
        "gamma = 1",
        "no triangle",
        "covering the screen",
        "saturation",
    ):
        assert part in names, part


def render(name, mode="hard", dtype=jnp.float32, edit=None):
    case = CASES[name]
    scene = build_scene(case, dtype)
    if edit:
        scene = edit(scene)
    kw = {} if mode == "hard" else dict(sigma=case.sigma, gamma=case.gamma)
    return scene, diffgz.rasterize(scene, mode, **kw), np.asarray(diffgz.render(scene, mode, **kw))


def without(index):
    import equinox as eqx

    def edit(scene):
        p = np.asarray(scene.mesh.positions).copy()
        p[index] = gradcheck.OFF
        return eqx.tree_at(lambda s: s.mesh.positions, scene, jnp.asarray(p, scene.dtype))

    return edit


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["hard", "soft"])
@pytest.mark.parametrize("name", ["degenerate: coincident vertices", "degenerate: two coincident vertices",
                                  "vertex behind the eye", "triangle straddling the eye"])  # fmt: skip
def test_skipped_triangles_draw_nothing_and_get_no_gradient(suite, name, mode):
    """raster.rasterize_hard, coverage.soft_terms, transform.to_screen: zero-area triangles and
    triangles with a vertex behind the eye draw nothing."""
    _, _, with_it = render(name, mode)
    _, _, alone = render(name, mode, edit=without(1))
    np.testing.assert_array_equal(with_it, alone)
    (row,) = [r for r in rows_of(suite, name) if r.mode == mode and r.dtype == "float32"]
    assert np.all(row.grads["positions"][1] == 0)


def test_collinear_in_model_space_is_a_sliver_on_screen():
    """Collinear model vertices are not exactly collinear after the float projection: the
    hard mode draws nothing (no pixel centre inside); the soft mode draws the sliver as a
    line of coverage about 1/2 (raster/coverage.py: a sliver's boundary distance is 0 along it)."""
    name = "degenerate: zero area (collinear)"
    _, _, with_it = render(name, "hard")
    _, _, alone = render(name, "hard", edit=without(1))
    np.testing.assert_array_equal(with_it, alone)
    _, soft, _ = render(name, "soft")
    w = np.asarray(soft.weight)
    tri = np.asarray(soft.tri)
    assert 0.4 < w[tri == 1].max() < 0.51  # about 1/2 (shared with the triangle behind)


def test_shared_edge_through_pixel_centres():
    """Hard: the top-left rule gives each centre on the shared edge to exactly one triangle;
    soft: the two coverages there are 1/2 each and add up to 1 (no background)."""
    from diffgz.pipeline import screen_space

    name = "edge through pixel centres (shared)"
    scene, frags, _ = render(name, "hard")
    screen = np.asarray(screen_space(scene)[0])
    # model x = 0 is screen x = 8
    assert np.all(screen[:2, [0, 0], 0] == [[SIZE // 2] * 2, [SIZE // 2] * 2])
    y = screen[0, :2, 1]
    rows = np.arange(int(np.ceil(y.min())), int(np.floor(y.max())) + 1)
    assert len(rows) >= 5
    tri = np.asarray(frags.tri)[rows, SIZE // 2, 0]
    assert np.all(tri < 2) and len(set(tri.tolist())) == 1  # one owner, by the top-left rule
    assert np.all(np.asarray(frags.weight)[rows, SIZE // 2, 0] == 1)
    _, soft, _ = render(name, "soft")
    inner = rows[1:-1]  # away from the tips, where only the two triangles reach
    np.testing.assert_allclose(np.asarray(soft.background)[inner, SIZE // 2], 0, atol=1e-6)


@pytest.mark.slow
def test_sign_rule_boundary_passes_no_gradient():
    """shade.lighting: at N.L = 0 exactly a light adds nothing and has zero gradient in L;
    at N.L = 1e-7 it is lit and its gradient in L is that of the lit side."""
    for name, lit in (("N.L = 0 exactly", False), ("N.L = +1e-7", True)):
        scene, _, image = render(name)
        ambient_only = np.float32(scene.material.ka[0] * scene.ambient[0])
        assert bool(np.any(image[..., 0] != ambient_only)) == lit  # exactly: N.L = 1e-7 adds 4e-8
        grad = jax.grad(
            lambda L: diffgz.render(
                scene.replace(lights=diffgz.Lights(L, scene.lights.color))
            ).sum()
        )(scene.lights.direction)
        assert bool(np.any(np.asarray(grad) != 0)) == lit


@pytest.mark.slow
def test_saturated_pixels_pass_no_gradient():
    """The colour clamp: where every lit pixel is saturated, Kd and the light colours get 0."""
    scene, frags, image = render("saturation: light colours 10")
    covered = np.asarray(frags.background) == 0
    assert np.all(image[covered] == 1)
    g = jax.grad(
        lambda kd, c: diffgz.render(
            scene.replace(
                material=diffgz.Material(
                    scene.material.ka, kd, scene.material.ks, scene.material.spec
                ),
                lights=diffgz.Lights(scene.lights.direction, c),
            )
        ).sum(),
        argnums=(0, 1),
    )(scene.material.kd, scene.lights.color)
    assert all(np.all(np.asarray(x) == 0) for x in g)


def test_z_fighting():
    """Hard: on equal depth the earlier triangle wins; soft: two coincident triangles take
    half each; three: the transmittance floor keeps the weights defined and equal."""
    _, frags, _ = render("coincident triangles (z-fighting)")
    tri = np.asarray(frags.tri)[..., 0]
    assert np.any(tri == 0) and not np.any(tri == 1)
    for name, n in (("coincident triangles (z-fighting)", 2), ("three coincident triangles", 3)):
        _, soft, _ = render(name, "soft")
        w = np.asarray(soft.weight)[8, 8]
        np.testing.assert_allclose(np.sort(w)[-n:], 1 / n, rtol=1e-5)


def test_zero_to_the_zero_is_one():
    """safe.safe_pow: 0^0 = 1 as powf; 0^s = 0 for s > 0; derivatives at base 0 are 0."""
    from diffgz.safe import safe_pow

    assert float(safe_pow(jnp.float32(0), jnp.float32(0))) == 1
    assert float(safe_pow(jnp.float32(0), jnp.float32(3))) == 0
    g = jax.grad(safe_pow, argnums=(0, 1))(jnp.float32(0), jnp.float32(0.5))
    assert all(float(x) == 0 for x in g)
    # s = 1e4 at R.E near 1: finite value and derivatives (no 0 * inf).
    v, gs = jax.value_and_grad(safe_pow, argnums=1)(jnp.float32(0.9999), jnp.float32(1e4))
    assert np.isfinite(float(v)) and np.isfinite(float(gs)) and float(gs) < 0


def test_faint_coverage_has_finite_derivatives():
    """A candidate of coverage 3.5e-19 (found in a teapot pose fit at 128 px: one pixel's
    Jacobian was NaN in every column, and the SVD of the error bars failed): the fade's
    width, the sum of coverage and the weights' normaliser fall below where -a / x^2
    overflows in float32. Forward and reverse derivatives of ``fade`` and ``aggregate`` must
    be finite, and the values stay as they were."""
    from diffgz.raster import coverage

    f32 = jnp.float32
    z_prime = jnp.asarray([0.65, 0.64, 0.3], f32)[:, None]
    gamma = f32(0.01)

    def weights(scale, covered):
        D = covered * scale
        key = coverage.key_of_coverage(D, z_prime)
        faded = coverage.fade(key, jnp.zeros_like(key[0]), D, gamma)
        w, background = coverage.aggregate(D, z_prime, gamma, faded)
        return jnp.concatenate([w.ravel(), background.ravel()])

    one = f32(1)
    # Under jit (where the NaN showed), compiled once for the three cases.
    forward_of = jax.jit(lambda s, c: jax.jvp(lambda s: weights(s, c), (s,), (one,))[1])
    reverse_of = jax.jit(jax.jacrev(weights))
    # A faint one beside a covering one; only faint ones.
    for D0 in ([0.88, 1e-20, 0.0], [0.88, 3.5e-19, 0.0], [3e-19, 2e-19, 0.0]):
        covered = jnp.asarray(D0, f32)[:, None]
        value = weights(one, covered)
        assert np.all(np.isfinite(np.asarray(value)))
        forward, reverse = forward_of(one, covered), reverse_of(one, covered)
        assert np.all(np.isfinite(np.asarray(forward))), (D0, forward)
        assert np.all(np.isfinite(np.asarray(reverse))), (D0, reverse)
    # The weights of a pixel with a covering candidate are unchanged by the faint one.
    covered = jnp.asarray([0.88, 3.5e-19, 0.0], f32)[:, None]
    np.testing.assert_allclose(
        np.asarray(weights(f32(1), covered))[[0, 3]], [0.88, 0.12], rtol=1e-6
    )


def test_materialized_and_materialized_gradient_change_no_value_or_derivative():
    """safe.materialized / materialized_gradient / materialized_value only decide what XLA
    keeps in memory: values, reverse- and forward-mode derivatives are those of the plain
    function; NaN stays NaN. materialized_value's derivatives hold no conditional."""
    from diffgz.safe import materialized, materialized_gradient, materialized_value

    def f(x, barrier):
        a, b, flag = barrier((jnp.sin(x), x * x, x > 0))
        return jnp.sum(jnp.where(flag, a * b, b))

    x = jnp.linspace(-1.0, 2.0, 7)
    plain = lambda x: f(x, lambda v: v)  # noqa: E731
    keyed = functools.partial(materialized, key=x)  # the predicate tests x[0] instead
    for barrier in (materialized, keyed, materialized_gradient, materialized_value):
        g = lambda x: f(x, barrier)  # noqa: E731
        assert float(g(x)) == float(plain(x))
        np.testing.assert_allclose(
            np.asarray(jax.grad(g)(x)), np.asarray(jax.grad(plain)(x)), rtol=1e-6
        )
        np.testing.assert_allclose(
            np.asarray(jax.jacfwd(g)(x)), np.asarray(jax.jacfwd(plain)(x)), rtol=1e-6
        )
        assert np.isnan(float(jax.jit(g)(x.at[0].set(jnp.nan))))

    def conditionals(barrier):  # in the primal program, and in its linearisation
        g = lambda x: f(x, barrier)  # noqa: E731
        linear = jax.linearize(g, x)[1]
        return [str(jax.make_jaxpr(h)(x)).count("cond[") for h in (g, linear)]

    assert conditionals(materialized) == [1, 1]
    assert conditionals(materialized_value) == [1, 0]
    # With a key, NaN there (and only there) makes every floating result NaN.
    poisoned = materialized((x, x > 0), key=x.at[3].set(jnp.nan).at[0].set(jnp.nan))
    assert np.all(np.isnan(np.asarray(poisoned[0]))) and poisoned[1].dtype == jnp.bool_
    clean = materialized((x.at[0].set(jnp.nan), x > 0), key=x)
    np.testing.assert_array_equal(np.asarray(clean[0])[1:], np.asarray(x)[1:])


@pytest.mark.slow
def test_stiff_fits_converge_or_stop_cleanly():
    fits = {f.name: f for f in stability.stiff_fits()}
    assert len(fits) == 6
    for f in fits.values():
        assert f.finite, f.name
        assert all(np.isfinite(e["loss"]) for e in f.history), f.name
        assert f.ok, (f.name, f.relative_error, f.message)
    corner = fits.pop("8-bit target (256 px), from ks=0.9, spec=2")
    assert (
        not corner.converged and "degenerate corner" in corner.message and "spec" in corner.message
    )
    for f in fits.values():  # the others reach 1e-3
        assert f.converged and f.relative_error <= 1e-3, (f.name, f.relative_error, f.message)
