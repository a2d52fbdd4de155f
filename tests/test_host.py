"""diffgz.compiler_options (diffgz.host): the XLA options that diffgz's programs compile with
change no image's bits, and its gradients only by float32 rounding."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffgz
from diffgz import host


def test_the_options_are_the_cpus_and_only_there():
    expected = host.CPU_OPTIONS if jax.default_backend() == "cpu" else {}
    assert diffgz.compiler_options() == expected


def images_and_gradients(scene, options):
    """Hard and soft images, and the gradients of their squared sums in the material and
    the light colours, from one program compiled with ``options``."""

    def loss(values, mode):
        s = eqx.tree_at(lambda s: (s.material, s.lights.color), scene, values)
        image = diffgz.render(s, mode)
        return jnp.sum(image**2), image

    def both(values):
        return {mode: jax.grad(loss, has_aux=True)(values, mode) for mode in ("hard", "soft")}

    values = (scene.material, scene.lights.color)
    return jax.jit(both, compiler_options=options)(values)


@pytest.mark.slow
def test_the_options_keep_every_image_bit_for_bit(course):
    """On the course's teapot, where YNNPACK's vertex transform rounds otherwise than XLA's
    (with YNNPACK off altogether, 5% of this image's values move, by up to 3e-6)."""
    if not diffgz.compiler_options():
        pytest.skip("no compiler options on this platform")
    scene = diffgz.load_scene(course.scenes / "pot4.cam.p.json").replace(width=64, height=64)
    plain = images_and_gradients(scene, None)
    tuned = images_and_gradients(scene, diffgz.compiler_options())
    for mode in ("hard", "soft"):
        (g_plain, image_plain), (g_tuned, image_tuned) = plain[mode], tuned[mode]
        assert image_plain.shape == (64, 64, 3)
        np.testing.assert_array_equal(np.asarray(image_tuned), np.asarray(image_plain))
        for a, b in zip(jax.tree_util.tree_leaves(g_plain), jax.tree_util.tree_leaves(g_tuned)):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-7)
