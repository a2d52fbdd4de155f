"""Plane-equation interpolation of per-vertex attributes at fragments.

HW2 solves Ax + By + Cz + D = 0 for z at each pixel; HW4 does the same for colours
(Gouraud) and normals (Phong). That plane is the screen-space linear function through the
three vertex values, i.e. sum_k b_k a_k with the screen-space barycentrics b_k that
rasterization puts in ``Fragments.bary``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .raster import Fragments


def _materialized(values):
    """``values``, computed once into memory before the per-pixel gather.

    XLA on the CPU fuses the elementwise work that produces per-vertex values into the
    gather that reads them, so the lighting of T x 3 vertices is redone for every pixel
    (Gouraud at 1024^2: 32 ms instead of 1.7 ms); an optimization_barrier does not stop
    it, a conditional does. The predicate is false only when the first value is NaN, and
    then the result is all NaN, as it would be anyway.
    """
    first = values.reshape(-1)[0]
    return jax.lax.cond(first == first, lambda v: v, lambda v: jnp.full_like(v, jnp.nan), values)


def interpolate(attributes: Float[Array, "t 3 c"], fragments: Fragments) -> Float[Array, "h w k c"]:
    """Per-vertex attributes (T, 3, C) at every fragment: (H, W, K, C).

    Fragments with no triangle (tri == T) get 0 (their barycentrics are 0).
    """
    T = attributes.shape[0]
    per_vertex = _materialized(attributes)[jnp.minimum(fragments.tri, T - 1)]  # (H, W, K, 3, C)
    a0, a1, a2 = per_vertex[..., 0, :], per_vertex[..., 1, :], per_vertex[..., 2, :]
    b = fragments.bary
    # a0 + b1 (a1 - a0) + b2 (a2 - a0): the same plane (the b_k sum to 1), rounded more
    # kindly; written out, since a contraction over the vertex axis fuses badly on the CPU.
    delta = b[..., 1:2] * (a1 - a0) + b[..., 2:3] * (a2 - a0)
    return jnp.where(fragments.tri[..., None] < T, a0 + delta, 0)


def per_triangle(values: Float[Array, "t c"], fragments: Fragments) -> Float[Array, "h w k c"]:
    """Per-triangle values (T, C) at every fragment (flat shading): (H, W, K, C)."""
    T = values.shape[0]
    return _materialized(values)[jnp.minimum(fragments.tri, T - 1)]
