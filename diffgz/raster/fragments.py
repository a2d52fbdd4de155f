"""The one fragment type that rasterization hands to shading, and its listed layouts.

``rasterize`` (hard or soft) always returns the dense layout, (H, W, K) per field, under
jit or not. Listing the fragments as rows for the pixels that have any is an explicit step,
``compact``, for re-shading a fixed raster at the cost of what is on screen; the type
records which layout it holds (``Fragments.layout``) and its triangle count.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.ad_checkpoint import checkpoint_name
from jaxtyping import Array, Float, Int

from . import kernel
from .binning import padded_size

LAYOUTS = ("dense", "rows", "slots")


class Fragments(eqx.Module):
    """What rasterization hands to shading: K candidate fragments per pixel.

    tri:         (*P, K) int32 triangle index; n_triangles (one past the last) where there
                 is none.
    weight:      (*P, K) how much each fragment contributes to the pixel (hard: 0 or 1).
    bary:        (*P, K, 3) screen-space barycentrics: the plane-equation interpolation
                 weights of the triangle's three vertices at the pixel centre.
    depth:       (*P, K) normalised screen z of the fragment, in [0, 1).
    background:  (*P) weight of the background colour (hard: 1 where nothing is drawn).
    truncated:   () int32 number of pixels that had more than K candidate fragments, of
                 which only the K of largest ``coverage.selection_key`` were kept (soft
                 mode; 0 in hard mode).
    n_triangles: static, the scene's triangle count T.
    sign_width:  () the width over which shading smooths the lighting's sign rule
                 (``lighting.lighting``): coverage.SIGN_WIDTH gamma in soft mode, so that
                 the soft image is continuous in the normals too; None in hard mode (the
                 rule as it is).
    layout:      static, one of LAYOUTS. "dense": P = (H, W), the image's pixels, and
                 ``pixel`` and ``image_shape`` are None; this is what ``rasterize``
                 returns. "rows" (``compact`` at K = 1): P = (F,), one row per pixel drawn,
                 ``pixel`` (F,) its flat index (H * W for a padding row) and
                 ``image_shape`` (H, W). "slots" (``compact`` at K > 1): the same, one row
                 (F, 1) per occupied soft slot, which composition adds into its pixel.
    """

    tri: Int[Array, "*pixels k"]
    weight: Float[Array, "*pixels k"]
    bary: Float[Array, "*pixels k 3"]
    depth: Float[Array, "*pixels k"]
    background: Float[Array, "*pixels"]
    truncated: Int[Array, ""]
    n_triangles: int = eqx.field(static=True)
    sign_width: Float[Array, ""] | None = None
    pixel: Int[Array, "f"] | None = None
    image_shape: tuple | None = eqx.field(static=True, default=None)
    layout: str = eqx.field(static=True, default="dense")

    def __check_init__(self):
        if self.layout not in LAYOUTS:
            raise ValueError(f"Fragments.layout must be one of {LAYOUTS}, got {self.layout!r}")
        listed = self.layout != "dense"
        if listed != (self.pixel is not None) or listed != (self.image_shape is not None):
            raise ValueError(
                f"Fragments.layout {self.layout!r}: pixel and image_shape are set "
                "for listed rows and only for them"
            )

    @property
    def listed(self) -> bool:
        """Whether the fragments are rows (``compact``), not the dense image layout."""
        return self.layout != "dense"


def rows_structure(n_triangles: int, image_shape: tuple, K: int, soft: bool):
    """The pytree structure of ``compact``'s rows of a raster (K candidates, soft mode or
    not), made without any fragments: to rebuild them from their leaves, as a program kept
    on disk returns them (``diffgz.programs.compact``)."""
    x = 0  # a stand-in leaf
    rows = Fragments(
        x,
        x,
        x,
        x,
        x,
        x,
        n_triangles,
        x if soft else None,
        x,
        tuple(image_shape),
        "slots" if K > 1 else "rows",
    )
    return jax.tree_util.tree_structure(rows)


def no_fragments(width: int, height: int, K: int, dtype) -> Fragments:
    """The fragments of a scene with no triangle: the background everywhere."""
    shape = (height, width, K)
    return Fragments(
        tri=jnp.zeros(shape, jnp.int32),
        weight=jnp.zeros(shape, dtype),
        bary=jnp.zeros((*shape, 3), dtype),
        depth=jnp.ones(shape, dtype),
        background=jnp.ones((height, width), dtype),
        truncated=jnp.zeros((), jnp.int32),
        n_triangles=0,
    )


def _take_rows(flat, index, fill):
    """Rows ``index`` of ``flat`` (n, ...), where ``index`` == n marks a padding row: fill."""
    n = flat.shape[0]
    rows = flat[jnp.minimum(index, n - 1)]
    pad = (index == n).reshape(-1, *([1] * (rows.ndim - 1)))
    return jnp.where(pad, fill, rows)


def compact(fragments: Fragments, size: int | None = None) -> Fragments:
    """The same fragments, listed as rows for the pixels that have any: re-shading then costs
    what is on screen, not what the image holds (the teapot covers a quarter of its image).

    K = 1 (hard): one row (F, 1) per pixel with a fragment or a background weight below 1;
    ``shade`` writes the rows into an image of the background. K > 1 (soft): one row (F, 1)
    per occupied slot (weight > 0), layout "slots"; composition adds the rows into their
    pixels as C_bg + sum_k w_k (C_k - C_bg), equal to the dense form since the weights and
    the background weight sum to 1. ``pixel`` (F,) gives each row's flat pixel index (H * W
    for padding rows, which weigh 0).

    size: the static number of rows; None counts them (concrete fragments only) and rounds
    up (``padded_size``). Raises if there are more rows than ``size``. Compact a fixed
    raster once, then re-shade it.
    """
    if fragments.listed:
        return fragments
    if size is None:
        if isinstance(fragments.weight, jax.core.Tracer):
            raise ValueError("compact() under jit needs a static size=")
        size = padded_size(int(_count_rows(fragments)))
    return _compact(fragments, size)


def _rows_used(fragments: Fragments):
    if fragments.tri.shape[-1] > 1:
        return (fragments.weight > 0).reshape(-1)
    return (jnp.any(fragments.weight > 0, axis=-1) | (fragments.background < 1)).reshape(-1)


def count_rows(fragments: Fragments):
    """The number of rows ``compact`` lists (pixels drawn, or soft slots occupied)."""
    return jnp.sum(_rows_used(fragments))


_count_rows = eqx.filter_jit(count_rows)


@eqx.filter_jit
def _compact(fragments: Fragments, size: int) -> Fragments:
    too_many = count_rows(fragments) > size
    message = f"diffgz: more rows than compact(size={size})"
    return eqx.error_if(list_rows(fragments, size), too_many, message)


# The name of the rows that ``list_rows`` lists (``jax.ad_checkpoint.checkpoint_name``): kept by
# a gradient where the shading is rematerialised (``pipeline.shade``).
LISTED_ROWS = "diffgz_listed_rows"


def list_rows(fragments: Fragments, size: int) -> Fragments:
    """``compact``'s rows at a static size, unchecked: rows past ``size`` are left out (the
    caller knows that there are at most ``size``: ``count_rows``)."""
    H, W, K = fragments.tri.shape
    used = _rows_used(fragments)
    n_rows = used.shape[0]  # H * W pixels, or H * W * K slots
    index = checkpoint_name(kernel.nonzero(used, size, n_rows), LISTED_ROWS)

    def take(a, fill):
        per_row = a.reshape(n_rows, 1, *a.shape[3:]) if K > 1 else a.reshape(n_rows, *a.shape[2:])
        return _take_rows(per_row, index, fill)

    pixel = jnp.minimum(index // K, H * W)  # padding rows: H * W
    return Fragments(
        tri=take(fragments.tri, fragments.n_triangles),
        weight=take(fragments.weight, 0),
        bary=take(fragments.bary, 0),
        depth=take(fragments.depth, 1),
        background=(
            jnp.zeros(size, fragments.weight.dtype) if K > 1 else take(fragments.background, 1)
        ),
        truncated=fragments.truncated,
        n_triangles=fragments.n_triangles,
        sign_width=fragments.sign_width,
        pixel=pixel.astype(jnp.int32),
        image_shape=(H, W),
        layout="slots" if K > 1 else "rows",
    )
