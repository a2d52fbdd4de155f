"""Composition: fragment colours and the background into the pixel colour.

    image = sum_k weight_k colour_k + background_weight * background

Hard mode has K = 1 and weights in {0, 1}, so a drawn pixel is exactly its fragment's
colour and an empty one exactly the background's.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .raster import Fragments


def compose(
    colors: Float[Array, "h w k 3"], fragments: Fragments, background: Float[Array, "3"]
) -> Float[Array, "h w 3"]:
    """Blend K fragment colours per pixel with the background by the fragments' weights."""
    weighted = jnp.sum(fragments.weight[..., None] * colors, axis=2)
    return weighted + fragments.background[..., None] * background
