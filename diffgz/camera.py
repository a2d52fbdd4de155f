"""Camera matrices of the Gz pipeline: Xsp (perspective to screen), Xpi (image to
perspective) and Xiw (world to image), as in SPEC.md, Transforms.

All functions are pure jnp and differentiable in the camera's numbers.
"""

from __future__ import annotations

import jax.numpy as jnp

from .safe import safe_normalize

MAXINT = 2147483647  # GzDepth's range; the course's Xsp scales z by it

# The renderer's default camera (SPEC.md, "The application scene"): used when none is put.
DEFAULT_POSITION = (-10.0, 5.0, -10.0)
DEFAULT_LOOKAT = (0.0, 0.0, 0.0)
DEFAULT_WORLDUP = (0.0, 1.0, 0.0)
DEFAULT_FOV = 35.0


def Xsp(width: int, height: int, dtype=jnp.float32):
    """Perspective (NDC) to screen: x to [0, xs], y flipped to [0, ys].

    The course scales z by MAXINT to fill the integer z-buffer. We keep screen z in [0, 1)
    instead (the course's z divided by MAXINT): the depth order, which is all the z-buffer
    uses, is the same, and soft depth weights (SoftRas) want a normalised depth.
    """
    xs, ys = width / 2.0, height / 2.0
    return jnp.array([[xs, 0, 0, xs], [0, -ys, 0, ys], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=dtype)


def Xpi(fov):
    """Image to perspective space; 1/d = tan(FOV/2), FOV in degrees."""
    fov = jnp.asarray(fov)
    inv_d = jnp.tan(jnp.deg2rad(fov) / 2)
    one, zero = jnp.ones_like(inv_d), jnp.zeros_like(inv_d)
    return jnp.stack(
        [
            jnp.stack([one, zero, zero, zero]),
            jnp.stack([zero, one, zero, zero]),
            jnp.stack([zero, zero, inv_d, zero]),
            jnp.stack([zero, zero, inv_d, one]),
        ]
    )


def Xiw(position, lookat, worldup):
    """World to image (camera) space.

    Z = unit(lookat - position); Y = unit(up - (up.Z) Z); X = Y x Z; rows X, Y, Z and the
    translation -(X.c, Y.c, Z.c) for camera position c.
    """
    position, lookat, worldup = map(jnp.asarray, (position, lookat, worldup))
    Z = safe_normalize(lookat - position)
    Y = safe_normalize(worldup - jnp.dot(worldup, Z) * Z)
    X = jnp.cross(Y, Z)
    R = jnp.stack([X, Y, Z])
    t = -(R @ position)
    top = jnp.concatenate([R, t[:, None]], axis=1)
    bottom = jnp.array([[0, 0, 0, 1]], dtype=top.dtype)
    return jnp.concatenate([top, bottom], axis=0)
