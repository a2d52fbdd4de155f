"""Plane-equation interpolation of per-vertex attributes at fragments.

HW2 solves Ax + By + Cz + D = 0 for z at each pixel; HW4 does the same for colours
(Gouraud) and normals (Phong). That plane is the screen-space linear function through the
three vertex values, i.e. sum_k b_k a_k with the screen-space barycentrics b_k that
rasterization puts in ``Fragments.bary``.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .raster.fragments import Fragments
from .safe import materialized, materialized_gradient


def interpolate(attributes: Float[Array, "t 3 c"], fragments: Fragments) -> Float[Array, "h w k c"]:
    """Per-vertex attributes (T, 3, C) at every fragment: (H, W, K, C).

    Fragments with no triangle (tri == T) get 0 (their barycentrics are 0).
    """
    return jnp.stack(interpolate_channels(attributes, fragments), axis=-1)


def interpolate_channels(attributes: Float[Array, "t 3 c"], fragments: Fragments) -> list:
    """``interpolate``, one (H, W, K) array per channel (the layout gradients run fast on)."""
    T, _, C = attributes.shape
    # One row of the three vertices' values per fragment (a gather whose gradient is one
    # scatter of rows), then each channel on its own.
    rows = materialized(attributes).reshape(T, 3 * C)[jnp.minimum(fragments.tri, T - 1)]
    # Columns by jnp.unstack, not by indexing: the gradient of a[..., i] for each i is a
    # zero-padded copy of the whole array per column, summed; unstack's is one stack.
    _, b1, b2 = jnp.unstack(fragments.bary, axis=-1)
    drawn = fragments.tri < T
    columns = jnp.unstack(rows, axis=-1)
    channels = []
    for c in range(C):
        a0, a1, a2 = columns[c], columns[C + c], columns[2 * C + c]
        # a0 + b1 (a1 - a0) + b2 (a2 - a0): the same plane (the b_k sum to 1), rounded more
        # kindly than sum_k b_k a_k.
        channels.append(jnp.where(drawn, a0 + (b1 * (a1 - a0) + b2 * (a2 - a0)), 0))
    # Each channel's cotangent once into memory: the 3 C columns' gradients read them, and
    # XLA would redo the backward pass of what follows (renormalising, shading) in each.
    return materialized_gradient(channels)


def per_triangle(values: Float[Array, "t c"], fragments: Fragments) -> Float[Array, "h w k c"]:
    """Per-triangle values (T, C) at every fragment (flat shading): (H, W, K, C)."""
    T = values.shape[0]
    return materialized(values)[jnp.minimum(fragments.tri, T - 1)]
