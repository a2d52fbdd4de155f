"""A batch of materials sharded over two (CPU) devices renders as the unsharded batch."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import equinox as eqx, jax, jax.numpy as jnp, numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
    import diffgz
    from diffgz.presets import default_scene

    assert len(jax.devices()) == 2, jax.devices()
    scene = default_scene(32, 32)
    kds = jnp.array([[0.2, 0.3, 0.4], [0.8, 0.7, 0.6], [0.5, 0.5, 0.5], [0.1, 0.9, 0.2]])
    for mode in ["hard", "soft"]:
        frags = diffgz.rasterize(scene, mode)

        @jax.jit
        def batch(kds):
            return jax.vmap(lambda kd: diffgz.shade(frags, eqx.tree_at(lambda s: s.material.kd, scene, kd)))(kds)

        plain = np.asarray(batch(kds))
        mesh = Mesh(np.array(jax.devices()), ("batch",))
        sharded_kds = jax.device_put(kds, NamedSharding(mesh, P("batch")))
        out = batch(sharded_kds)
        assert len(out.sharding.device_set) == 2, out.sharding
        np.testing.assert_array_equal(np.asarray(out), plain)
    # A batch of cameras through rasterize + shade, sharded the same way. The partitioned
    # program rounds differently; in float32 soft mode the weights amplify that by up to
    # 1 / gamma, and a float32 key quantum may reorder two candidates the fade then weighs
    # by up to 1.5 / coverage.FADE quanta (raster/coverage.py); in float64 keys are exact.
    for dtype, atol in (("float32", {"hard": 1e-5, "soft": 1e-4}), ("float64", {"hard": 1e-11, "soft": 1e-11})):
        with jax.enable_x64(dtype == "float64"):
            scene = default_scene(32, 32, dtype=jnp.dtype(dtype))
            positions = jnp.array([[13.2, -8.7, -14.8], [12.0, -9.5, -15.5], [13.0, -8.0, -14.0], [14.0, -9.0, -15.0]],
                                  dtype)
            for mode in ["hard", "soft"]:
                render = jax.jit(jax.vmap(lambda p: diffgz.render(eqx.tree_at(lambda s: s.camera.position, scene, p),
                                                                  mode)))
                ref = np.asarray(render(positions))
                got = render(jax.device_put(positions, NamedSharding(mesh, P("batch"))))
                assert len(got.sharding.device_set) == 2 and got.dtype == jnp.dtype(dtype)
                np.testing.assert_allclose(np.asarray(got), ref, atol=atol[mode], err_msg=f"{dtype} {mode}")
    print("sharded ok")
    """
)


@pytest.mark.slow
def test_sharded_batch_matches_unsharded():
    env = dict(
        os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu"
    )
    result = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "sharded ok" in result.stdout
