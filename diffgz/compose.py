"""Composition: fragment colours and the background into the pixel colour.

    image = sum_k weight_k colour_k + background_weight * background

Hard mode has K = 1 and weights in {0, 1}, so a drawn pixel is exactly its fragment's
colour and an empty one exactly the background's.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .raster.fragments import Fragments
from .raster.coverage import UNROLLED_UP_TO


def compose(
    colors: Float[Array, "... k 3"], fragments: Fragments, background: Float[Array, "3"]
) -> Float[Array, "h w 3"]:
    """Blend K fragment colours per pixel with the background by the fragments' weights.

    Dense fragments (H, W, K) give the image directly; rows (F, K) (``compact``) are
    scattered into an image of the background; slot rows are added into it.
    """
    H, W = fragments.image_shape if fragments.listed else fragments.background.shape
    if fragments.layout == "slots":  # one row per occupied slot: add each into its pixel
        # Channel by channel: the weight's gradient is then a sum of three products, not a
        # reduction over a trailing axis of 3 (slow on the CPU).
        w = fragments.weight
        # jnp.unstack, not colors[..., c] (``interpolate.interpolate_channels``).
        delta = jnp.stack(
            [w * (a - background[c]) for c, a in enumerate(jnp.unstack(colors, axis=-1))], axis=-1
        )
        image = jnp.broadcast_to(background, (H * W, 3)).astype(delta.dtype)
        return image.at[fragments.pixel].add(delta[:, 0, :], mode="drop").reshape(H, W, 3)
    # The K terms added in order: a reduction's rounding would depend on how XLA fuses it
    # (under grad, differently), and the image must not. Written out up to UNROLLED_UP_TO
    # terms, the K fragments taken apart by jnp.unstack (``interpolate.interpolate_channels``);
    # beyond, a loop (compile time), whose gradient holds one (H, W, K) accumulator.
    w = fragments.weight
    K = w.shape[-1]
    pixels = fragments.background[..., None] * background
    if K <= UNROLLED_UP_TO:
        for w_k, colors_k in zip(jnp.unstack(w, axis=-1), jnp.unstack(colors, axis=-2)):
            pixels = pixels + w_k[..., None] * colors_k
    else:
        w_first, colors_first = jnp.moveaxis(w, -1, 0), jnp.moveaxis(colors, -2, 0)  # (K, ...)
        pixels = jax.lax.fori_loop(
            0, K, lambda k, p: p + w_first[k][..., None] * colors_first[k], pixels
        )
    if not fragments.listed:
        return pixels
    image = jnp.broadcast_to(background, (H * W, 3)).astype(pixels.dtype)
    return image.at[fragments.pixel].set(pixels, mode="drop").reshape(H, W, 3)
