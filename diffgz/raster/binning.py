"""Tile binning: which (triangle, tile) pairs the rasterizer evaluates, and their edges.

Cost grows with what is on screen, not with pixels x triangles: each triangle is binned
into the square tiles its pixel bounding box touches, and only those (triangle, tile)
pairs are evaluated. Their number depends on the scene's numbers, so the pairs are never
listed: ``Bins`` keeps each triangle's tile range and the running count, and the pairs are
visited in chunks of a static size (``chunk_size``, from the shapes alone) by a loop whose
trip count is traced (``pair_chunks``). Nothing is sized from a count, nothing overflows,
and the working set is the image plus one chunk, whatever the scene.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array

DEFAULT_TILE = 4


class Bins(eqx.Module):
    """Per-triangle binning (all (T, ...) but ``total``): the implicit (triangle, tile) list.

    Pair p belongs to the triangle whose cumulative tile count ``ends`` first exceeds p; its
    tiles run row by row over ``tile_span`` from ``tile_lo``. Only the pixels of a tile inside
    the triangle's box (``box_lo`` to ``box_hi``) are its fragments: a pixel centre outside
    the box cannot be inside the triangle, and rounding must not say otherwise. Triangles that
    draw nothing (behind the eye, zero area, off screen, not finite) have no tiles.
    """

    x: Array  # (T, 3) screen x of the vertices
    y: Array
    z: Array
    area2: Array  # (T,) twice the signed screen area
    valid: Array  # (T,) drawn at all: in front, not degenerate, touches the image
    box_lo: Array  # (T, 2) int32 first pixel (x, y) of the bounding box of pixel centres
    box_hi: Array  # (T, 2) int32 last pixel (x, y), inclusive
    tile_lo: Array  # (T, 2) first tile (tx, ty) of the pixel bounding box
    tile_span: Array  # (T, 2) number of tiles in x and y
    n_tiles: Array  # (T,) tiles touched (0 for invalid triangles)
    ends: Array  # (T,) int32 cumulative sum of n_tiles
    total: Array  # () int32 number of pairs


# Edge k is opposite vertex k: it runs from vertex EDGE_START[k] to vertex EDGE_END[k].
EDGE_START = (1, 2, 0)
EDGE_END = (2, 0, 1)
MAX_PAIRS = (1 << 31) - 1  # the pair count is an int32


def bin_triangles(screen, in_front, width, height, tile=DEFAULT_TILE, grow=0.0) -> Bins:
    """Bin triangles into tiles. grow: pixels by which the bounding boxes grow (soft
    coverage reaches outside). Raises (at run time) if the pairs would pass MAX_PAIRS."""
    x, y, z = screen[..., 0], screen[..., 1], screen[..., 2]
    area2 = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    # Pixel centres that can be inside: ceil(min) .. floor(max), clipped to the image. The
    # three vertices written out: reductions over a trailing axis of 3 are slow on the CPU.
    lowest = lambda a: jnp.minimum(jnp.minimum(a[:, 0], a[:, 1]), a[:, 2])  # noqa: E731
    highest = lambda a: jnp.maximum(jnp.maximum(a[:, 0], a[:, 1]), a[:, 2])  # noqa: E731
    lo_x = jnp.maximum(jnp.ceil(lowest(x) - grow), 0)
    hi_x = jnp.minimum(jnp.floor(highest(x) + grow), width - 1)
    lo_y = jnp.maximum(jnp.ceil(lowest(y) - grow), 0)
    hi_y = jnp.minimum(jnp.floor(highest(y) + grow), height - 1)
    finite = functools.reduce(
        jnp.logical_and, [jnp.isfinite(a[:, k]) for a in (x, y, z) for k in range(3)]
    )
    # Zero-area triangles cover nothing: their edge functions vanish everywhere.
    valid = in_front & finite & (area2 != 0) & (lo_x <= hi_x) & (lo_y <= hi_y)
    # Clip before the integer cast so that huge coordinates cannot overflow it.
    lo = jnp.stack([jnp.clip(lo_x, 0, width - 1), jnp.clip(lo_y, 0, height - 1)], -1)
    hi = jnp.stack([jnp.clip(hi_x, 0, width - 1), jnp.clip(hi_y, 0, height - 1)], -1)
    box_lo, box_hi = lo.astype(jnp.int32), hi.astype(jnp.int32)
    tile_lo = box_lo // tile  # of non-negative integers: as exact as in floats, and cheaper
    tile_span = box_hi // tile - tile_lo + 1
    n_tiles = jnp.where(valid, tile_span[:, 0] * tile_span[:, 1], 0)
    ends = jnp.cumsum(n_tiles)
    total = ends[-1] if ends.shape[0] else jnp.zeros((), jnp.int32)  # checked by pair_chunks
    return Bins(x, y, z, area2, valid, box_lo, box_hi, tile_lo, tile_span, n_tiles, ends, total)


def count_pairs(screen, in_front, width: int, height: int, tile: int = DEFAULT_TILE, grow=0.0):
    """Number of (triangle, tile) pairs the rasterizer will evaluate."""
    return bin_triangles(screen, in_front, width, height, tile, grow).total


MAX_CHUNK = 1 << 15  # pairs a loop step evaluates at most (x tile^2 pixels each)


def chunk_size(n_triangles: int, width: int, height: int, tile: int = DEFAULT_TILE) -> int:
    """Pairs per loop step: a static size from the shapes alone (never from a count), about
    what an ordinary scene needs in one step (8 pairs a triangle, 4 a tile: the peers' 1k
    sphere at 256 x 256, whose triangles are large on screen, needs 21 a triangle) and at
    most MAX_CHUNK, so that the working set stays bounded whatever the scene."""
    n_tiles = -(-width // tile) * -(-height // tile)
    return min(MAX_CHUNK, padded_size(8 * n_triangles + 4 * n_tiles))


def padded_size(n: int) -> int:
    """A static size for n items: the next of 256, 288, 320, ... 448, 512, 576, ... (a power
    of two times 1 to 1.875 in eighths), so that similar sizes share one compiled program
    while at most 1/8 of the size is padding."""
    n = max(256, int(n))
    step = 1 << max(0, n.bit_length() - 4)  # an eighth of the power of two below n
    return -(-n // step) * step


def oriented_edges(s: Bins, tri):
    """Oriented edge functions of triangles ``tri``, per edge (each (P, 3)).

    Returns (A_c, B_c, xu, yu, orient, A, B): E(px, py) = orient (A_c (px - xu) + B_c (py -
    yu)), positive inside, with (A, B) = orient (A_c, B_c) its gradient. Each edge is first
    set up in a canonical direction (from its endpoint with the smaller (y, x)), so the two
    triangles sharing an edge compute exactly negated values and the top-left rule gives
    every sample on it to exactly one of them.
    """
    X, Y = s.x[tri], s.y[tri]
    xa, ya = X[:, EDGE_START], Y[:, EDGE_START]
    xb, yb = X[:, EDGE_END], Y[:, EDGE_END]
    swap = (ya > yb) | ((ya == yb) & (xa > xb))
    xu, yu = jnp.where(swap, xb, xa), jnp.where(swap, yb, ya)
    xv, yv = jnp.where(swap, xa, xb), jnp.where(swap, ya, yb)
    A_c = yu - yv
    B_c = xv - xu
    orient = jnp.sign(s.area2[tri])[:, None] * jnp.where(swap, -1, 1).astype(X.dtype)
    return A_c, B_c, xu, yu, orient, A_c * orient, B_c * orient


def edge_values(A_c, B_c, xu, yu, orient, fx, fy):
    """E at pixel centres (fx, fy) (P, n): (P, 3, n), in one order of operations that the
    kernel repeats (``kernel._zbuffer``): orient ((B_c (fy - yu)) + A_c (fx - xu))."""
    col = lambda a: a[:, :, None]  # noqa: E731
    row = col(B_c) * (fy[:, None, :] - col(yu))
    return (col(A_c) * (fx[:, None, :] - col(xu)) + row) * col(orient)


class Pairs(NamedTuple):
    """One chunk of the pair list: triangle, tile origin (pixels) and whether it is a pair."""

    tri: Array
    ox: Array
    oy: Array
    live: Array

    def in_box(self, s: Bins, px, py):
        """Whether pixels (px, py) (one row per pair) lie in their triangle's box."""
        lo, hi = s.box_lo[self.tri], s.box_hi[self.tri]
        return (px >= lo[:, :1]) & (px <= hi[:, :1]) & (py >= lo[:, 1:]) & (py <= hi[:, 1:])


def chunk_pairs(s: Bins, start, chunk: int, tile: int) -> Pairs:
    """Pairs start .. start + chunk - 1 (those past ``total`` are not live)."""
    p = start + jnp.arange(chunk, dtype=jnp.int32)
    tri = jnp.minimum(jnp.searchsorted(s.ends, p, side="right"), s.x.shape[0] - 1)
    tri = tri.astype(jnp.int32)
    q = p - (s.ends[tri] - s.n_tiles[tri])
    span_x = s.tile_span[tri, 0]
    tx = s.tile_lo[tri, 0] + q % span_x
    ty = s.tile_lo[tri, 1] + q // span_x
    return Pairs(tri, tx * tile, ty * tile, p < s.total)


def plane_depth(z0, zx, zy, x0, y0, fx, fy):
    """Depth z0 + zy (fy - y0) + zx (fx - x0) of a plane through (x0, y0, z0), in the order
    of operations that the kernel repeats (``kernel._zbuffer``)."""
    return (z0 + zy * (fy - y0)) + zx * (fx - x0)


def tile_pixels(tile: int):
    """Pixel offsets (dx, dy) inside a tile, row-major, int32."""
    d = jnp.arange(tile, dtype=jnp.int32)
    return jnp.tile(d, tile), jnp.repeat(d, tile)


def pair_chunks(s: Bins, chunk: int):
    """Loop steps that cover the pairs: ceil(total / chunk), traced. The pure-JAX path's pair
    list is int32: past 2^31 pairs it is an error (the count in floats, where the int32 sum
    wraps). The kernels walk each triangle's box and have no such list: their programs hold
    no error check, which (a host callback) would keep them out of the compilation cache."""
    total = eqx.error_if(
        s.total,
        jnp.sum(s.n_tiles.astype(jnp.float32)) > MAX_PAIRS,
        f"diffgz: more than {MAX_PAIRS} (triangle, tile) pairs; render at a smaller size",
    )
    return (total + (chunk - 1)) // chunk
