"""Plane-equation interpolation of per-vertex attributes at fragments.

HW2 solves Ax + By + Cz + D = 0 for z at each pixel; HW4 does the same for colours
(Gouraud) and normals (Phong). That plane is the screen-space linear function through the
three vertex values, i.e. sum_k b_k a_k with the screen-space barycentrics b_k that
rasterization puts in ``Fragments.bary``.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .raster import Fragments
from .safe import materialized


def interpolate(attributes: Float[Array, "t 3 c"], fragments: Fragments) -> Float[Array, "h w k c"]:
    """Per-vertex attributes (T, 3, C) at every fragment: (H, W, K, C).

    Fragments with no triangle (tri == T) get 0 (their barycentrics are 0).
    """
    T = attributes.shape[0]
    per_vertex = materialized(attributes)[jnp.minimum(fragments.tri, T - 1)]  # (H, W, K, 3, C)
    a0, a1, a2 = per_vertex[..., 0, :], per_vertex[..., 1, :], per_vertex[..., 2, :]
    b = fragments.bary
    # a0 + b1 (a1 - a0) + b2 (a2 - a0): the same plane (the b_k sum to 1), rounded more
    # kindly; written out, since a contraction over the vertex axis fuses badly on the CPU.
    delta = b[..., 1:2] * (a1 - a0) + b[..., 2:3] * (a2 - a0)
    return jnp.where(fragments.tri[..., None] < T, a0 + delta, 0)


def per_triangle(values: Float[Array, "t c"], fragments: Fragments) -> Float[Array, "h w k c"]:
    """Per-triangle values (T, C) at every fragment (flat shading): (H, W, K, C)."""
    T = values.shape[0]
    return materialized(values)[jnp.minimum(fragments.tri, T - 1)]
