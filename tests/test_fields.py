"""fitting.fields: one table of the fittable fields, from which --fit names, --init values,
reading and setting the scene and the result's nesting are derived."""

from __future__ import annotations

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffgz.camera
from diffgz.presets import default_scene
from fitting.errors import FitError
from fitting.bijectors import plane_frame
from fitting.fields import FIELDS, field, names_help
from fitting.params import host_camera, make_spec


@pytest.fixture(scope="module")
def scene():
    return default_scene(16, 16)


def every_field_name(scene):
    L = scene.lights.color.shape[0]
    per_light = [f"{t.name}{i}" for t in FIELDS if t.per_light for i in range(L)]
    return per_light + [t.name for t in FIELDS if not t.per_light]


def test_every_field_reads_sets_and_nests_at_its_scene_path(scene):
    L = scene.lights.color.shape[0]
    for name in every_field_name(scene):
        f = field(name)
        value = f.value(scene)
        new = value + 0.25  # inside every range from the default scene's values
        moved = f.set(scene, jnp.asarray(new))
        assert np.allclose(field(name).value(moved), new, atol=1e-6), name
        for other in every_field_name(scene):  # and nothing else changes
            if other != name:
                unchanged = np.array_equal(field(other).value(moved), field(other).value(scene))
                assert unchanged, (name, other)
        nested = {}
        f.nest(nested, "v", L)
        head, _, tail = f.label.replace(f"[{f.index}]", "").partition(".")
        got = nested[head][f.index] if f.index is not None else nested[head]
        assert (got[tail] if tail else got) == "v", (name, nested)


def test_q_u_and_the_scene_round_trip_through_every_bijector(scene):
    names = every_field_name(scene)
    spec = make_spec(names, scene, gauge="report", mode="soft")
    assert spec.names == names and spec.size == sum(field(n).size for n in names)
    q = spec.q_of_scene(scene)
    q_back = np.asarray(spec.q_of_u(jnp.asarray(spec.u_of_q(q))))
    assert np.allclose(q_back, q, rtol=1e-5, atol=1e-5)
    applied = spec.apply(scene, jnp.asarray(q))
    for name in names:
        assert np.allclose(field(name).value(applied), field(name).value(scene), atol=1e-6), name
    # Traceable: the gradient reaches q through the field's path, and only there (the lookat's
    # offsets move it along the image's right and up).
    g = np.asarray(jax.grad(lambda q: jnp.sum(spec.apply(scene, q).camera.lookat))(jnp.asarray(q)))
    lookat = spec.components.index("lookat[u]")
    _, right, up = plane_frame(host_camera(scene))
    np.testing.assert_allclose(g[lookat : lookat + 2], [right.sum(), up.sum()], rtol=1e-6)
    assert np.count_nonzero(g) == 2


def test_lookat_is_a_row_of_the_table_and_moves_geometry(scene):
    assert "lookat" in names_help()
    spec = make_spec(["lookat"], scene, mode="soft")
    assert spec.components == ["lookat[u]", "lookat[v]"] and spec.moves_geometry()
    assert spec.nested({"lookat": np.ones(3)}, 2) == {"camera": {"lookat": [1.0, 1.0, 1.0]}}
    with pytest.raises(FitError, match="moves edges: use --mode soft"):
        make_spec(["lookat"], scene, mode="hard")


def test_a_lookat_has_the_two_degrees_of_freedom_the_image_sees(scene):
    """A lookat is the point where its line of sight crosses the scene's lookat plane: one
    moved along its line of sight has the same offsets (and renders the same image)."""
    spec = make_spec(["camera", "lookat"], scene, mode="soft")
    camera = host_camera(scene)
    origin, right, up = plane_frame(camera)
    assert abs(right @ up) < 1e-12 and abs(np.cross(up, right) @ (origin - camera.position)) > 0
    eye = camera.position + np.array([0.3, -0.2, 0.1])
    aim = origin + 0.4 * right - 0.25 * up
    for far in (1.0, 2.5, 0.3):  # the same line of sight from eye, at three distances
        point = eye + far * (aim - eye)
        q = spec.q_of_scene(scene, {"camera": eye, "lookat": point})
        np.testing.assert_allclose(q[3:], [0.4, -0.25], atol=1e-12)
    np.testing.assert_allclose(spec.q_of_scene(scene)[3:], 0, atol=1e-12)
    p = np.asarray(spec.apply(scene, jnp.asarray(q)).camera.lookat)
    np.testing.assert_allclose(p, aim, atol=1e-5)
    with pytest.raises(FitError, match="not lie in front of the scene's camera"):
        spec.q_of_scene(scene, {"lookat": 2 * camera.position - origin})


def test_the_lookat_plane_is_the_images_right_and_up(scene):
    """plane_frame's right and up are the rows X and Y of the camera's Xiw (on the host in
    float64 and traced), so lookat[u] > 0 moves what the camera sees to the image's left;
    a worldup along the line of sight gives finite axes and gradients, not NaN."""
    camera = host_camera(scene)
    R = np.asarray(diffgz.camera.Xiw(camera.position, camera.lookat, camera.worldup))[:3, :3]
    for xp in (np, jnp):
        _, right, up = plane_frame(camera, xp)
        np.testing.assert_allclose(np.asarray(right), R[0], atol=1e-6)
        np.testing.assert_allclose(np.asarray(up), R[1], atol=1e-6)

    def with_up(up):
        return types.SimpleNamespace(**{**vars(camera), "worldup": up})

    along = camera.lookat - camera.position
    for xp in (np, jnp):
        _, right, up = plane_frame(with_up(along), xp)
        # At most a rounding error's direction, as in Xiw: finite either way.
        assert np.all(np.isfinite(np.asarray(right))) and np.all(np.isfinite(np.asarray(up)))
    grad = jax.grad(lambda w: jnp.sum(plane_frame(with_up(w), jnp)[1]))
    assert np.all(np.isfinite(np.asarray(grad(jnp.asarray(along, jnp.float32)))))


def test_error_bars_from_a_non_finite_jacobian_are_refused_with_the_reason():
    """``uncertainty.analyse`` on a Jacobian with a NaN row (a renderer bug) gives no standard
    errors and says why, instead of failing in the SVD and losing the fit."""
    from fitting.uncertainty import analyse

    spec = make_spec(["kd", "spec"], default_scene(), mode="hard")
    n, m = len(spec.components), 40
    J = np.random.default_rng(0).normal(size=(m, n))
    r = np.zeros(m)
    problem = types.SimpleNamespace(spec=spec, n_residuals=m)
    report, se, meaningful = analyse(problem, spec.q_of_scene(default_scene()), (J, r))
    assert report["rank"] == n and np.all(np.isfinite(se[meaningful]))  # the finite case
    J[7, 1] = np.nan
    report, se, meaningful = analyse(problem, spec.q_of_scene(default_scene()), (J, r))
    assert report["non_finite"] == 1 and not report["identifiable"]
    assert "NaN or Inf entries in 1 of 40 residuals" in report["why"]
    assert np.all(np.isnan(se)) and not meaningful.any() and se.shape == (n,)
