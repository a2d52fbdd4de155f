"""Property-based fuzzing: random meshes (degenerate triangles included), cameras, lights,
materials, sigma and gamma never give NaN or Inf in the image or in any gradient.

Shapes are fixed across examples (6 triangles, 12 x 12, 2 lights), so one compilation
serves them all. Every example is drawn from a seed; a failure prints it (and hypothesis's
reproduction blob).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis", reason="pip install -e '.[dev]' for the fuzz test")
from hypothesis import HealthCheck, given, note, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import diffgz  # noqa: E402
from diffgz.scene import Lights, Material, Mesh, make_scene  # noqa: E402

T, SIZE, L = 6, 12, 2
EXAMPLES = 1000


def fuzz_scene(seed, degenerate, zero_normal, zero_light, spec, fov, distance):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-2, 2, (T, 3, 3))
    if degenerate == "collinear":
        p[0, 2] = 0.5 * (p[0, 0] + p[0, 1])
    elif degenerate == "coincident":
        p[0, 1] = p[0, 2] = p[0, 0]
    elif degenerate == "sliver":
        p[0, 2] = 0.5 * (p[0, 0] + p[0, 1]) + 1e-6
    elif degenerate == "z-fighting":
        p[1] = p[0]
    elif degenerate == "huge":
        p = p * 1e6
    n = rng.normal(size=(T, 3, 3))
    if zero_normal:
        n[1] = 0
    view = rng.normal(size=3)
    view /= np.linalg.norm(view)
    position = view * distance
    up = rng.normal(size=3)
    if np.linalg.norm(np.cross(up, view)) < 1e-3:
        up = np.array([0.0, 1.0, 0.0]) if abs(view[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    direction = rng.normal(size=(L, 3))
    if zero_light:
        direction[0] = 0
    f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    scale = 1e-6 if degenerate == "huge" else 1.0
    # Drawn in this order (the scenes depend on it); a Material as it is, with Ks an array.
    camera = dict(position=position, lookat=rng.uniform(-0.5, 0.5, 3), worldup=up, fov=fov)
    lights = Lights(f32(direction), f32(rng.uniform(0, 10, (L, 3))))
    ambient = rng.uniform(0, 1, 3)
    ka, kd, ks = (f32(rng.uniform(0, 1, 3)) for _ in range(3))
    return make_scene(
        Mesh(f32(p), f32(n)),
        camera=camera,
        lights=lights,
        ambient=ambient,
        material=Material(ka, kd, ks, f32(spec)),
        matrices=np.diag([scale, scale, scale, 1.0])[None],
        width=SIZE,
        height=SIZE,
        interp="normals",
    )


WEIGHTS = jnp.asarray(np.random.default_rng(1).uniform(0.5, 1.5, (SIZE, SIZE, 3)), jnp.float32)


def _loss(scene, mode, sigma, gamma):
    kw = {} if mode == "hard" else dict(sigma=sigma, gamma=gamma)
    image = diffgz.render(scene, mode, **kw)
    return jnp.sum(WEIGHTS * image), image


@eqx.filter_jit
def check(scene, sigma, gamma):
    """(all finite, per-mode details) for the image and the gradient in every float leaf."""
    out = {}
    for mode in ("hard", "soft"):
        (_, image), grads = eqx.filter_value_and_grad(_loss, has_aux=True)(
            scene, mode, sigma, gamma
        )
        leaves = [g for g in jax.tree_util.tree_leaves(grads) if eqx.is_inexact_array(g)]
        out[mode] = (
            jnp.all(jnp.isfinite(image)),
            jnp.all(jnp.stack([jnp.all(jnp.isfinite(g)) for g in leaves])),
        )
    return out


@pytest.mark.slow
@settings(
    max_examples=EXAMPLES,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    seed=st.integers(0, 2**32 - 1),
    degenerate=st.sampled_from(["none", "collinear", "coincident", "sliver", "z-fighting", "huge"]),
    zero_normal=st.booleans(),
    zero_light=st.booleans(),
    spec=st.one_of(st.sampled_from([0.0, 1.0, 32.0, 1e3, 1e4]), st.floats(0, 1e4)),
    fov=st.one_of(st.sampled_from([1.0, 179.0]), st.floats(1, 179)),
    distance=st.floats(2.5, 100),
    log_sigma=st.floats(-4, 1),
    log_gamma=st.floats(-6, 0),
)
def test_no_nan_or_inf_anywhere(
    seed, degenerate, zero_normal, zero_light, spec, fov, distance, log_sigma, log_gamma
):
    note(
        f"seed {seed}: fuzz_scene({seed}, {degenerate!r}, {zero_normal}, {zero_light}, {spec}, "
        f"{fov}, {distance}); sigma 10^{log_sigma}, gamma 10^{log_gamma}"
    )
    scene = fuzz_scene(seed, degenerate, zero_normal, zero_light, spec, fov, distance)
    result = check(scene, jnp.float32(10**log_sigma), jnp.float32(10**log_gamma))
    for mode, (image_ok, grad_ok) in result.items():
        assert bool(image_ok), f"{mode} image not finite (seed {seed})"
        assert bool(grad_ok), f"{mode} gradient not finite (seed {seed})"


@pytest.mark.slow
def test_the_check_can_fail():
    """The property is not vacuous: a NaN input is reported in both the image and gradient."""
    scene = fuzz_scene(0, "none", False, False, 32.0, 60.0, 10.0)
    nan = eqx.tree_at(lambda s: s.material.kd, scene, jnp.full(3, jnp.nan, jnp.float32))
    result = check(nan, jnp.float32(0.5), jnp.float32(0.01))
    assert not any(bool(a) and bool(b) for a, b in result.values())
    ok = check(scene, jnp.float32(0.5), jnp.float32(0.01))
    assert all(bool(a) and bool(b) for a, b in ok.values())
