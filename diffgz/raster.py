"""Rasterization: screen-space triangles to fragments.

Hard mode (SPEC.md, Rasterization): pixel centres at integer (x, y), (0, 0) upper-left;
a pixel is covered when the three edge functions agree in sign (either winding), with a
top-left rule for samples exactly on an edge; a z-buffer starting at MAXINT (here 1.0)
keeps a fragment when its z is strictly less, so on equal z the earlier triangle wins.

Cost grows with what is on screen, not with pixels x triangles: each triangle is binned
into the square tiles its pixel bounding box touches, and only those (triangle, tile)
pairs are evaluated. Their number depends on the scene's numbers, so the pairs are never
listed: ``Bins`` keeps each triangle's tile range and the running count, and the pairs are
visited in chunks of a static size (``chunk_size``, from the shapes alone) by a loop whose
trip count is traced. Nothing is sized from a count, nothing overflows, and the working set
is the image plus one chunk, whatever the scene. Which triangle (or which K candidates) a
pixel keeps is discrete and needs no gradient; the fragments' barycentrics, depths and
weights are then evaluated differentiably from the triangle ids, as nvdiffrast does.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from . import kernel, soft
from .safe import materialized, materialized_gradient

DEFAULT_TILE = 4


class Fragments(eqx.Module):
    """What rasterization hands to shading: K candidate fragments per pixel.

    tri:         (H, W, K) int32 triangle index; n_triangles (one past the last) where there
                 is none.
    weight:      (H, W, K) how much each fragment contributes to the pixel (hard: 0 or 1).
    bary:        (H, W, K, 3) screen-space barycentrics: the plane-equation interpolation
                 weights of the triangle's three vertices at the pixel centre.
    depth:       (H, W, K) normalised screen z of the fragment, in [0, 1).
    background:  (H, W) weight of the background colour (hard: 1 where nothing is drawn).
    truncated:   () int32 number of pixels that had more than K candidate fragments, of
                 which only the K of largest ``soft.selection_key`` were kept (soft mode; 0
                 in hard mode).
    n_triangles: static, the scene's triangle count T.
    sign_width:  () the width over which shading smooths the lighting's sign rule
                 (``lighting.lighting``): soft.SIGN_WIDTH gamma in soft mode, so that the
                 soft image is continuous in the normals too; None in hard mode (the rule
                 as it is).

    ``rasterize`` always returns this dense layout, under jit or not. ``compact`` lists the
    same fragments as rows for the pixels that have any (``pixel`` and ``image_shape`` set;
    ``slots`` for one row per occupied soft slot), an explicit step for re-shading.
    """

    tri: Int[Array, "h w k"]
    weight: Float[Array, "h w k"]
    bary: Float[Array, "h w k 3"]
    depth: Float[Array, "h w k"]
    background: Float[Array, "h w"]
    truncated: Int[Array, ""]
    n_triangles: int = eqx.field(static=True)
    sign_width: Float[Array, ""] | None = None
    pixel: Int[Array, "f"] | None = None
    image_shape: tuple | None = eqx.field(static=True, default=None)
    slots: bool = eqx.field(static=True, default=False)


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
    per occupied slot (weight > 0), ``slots=True``; composition adds the rows into their
    pixels as C_bg + sum_k w_k (C_k - C_bg), equal to the dense form since the weights and
    the background weight sum to 1. ``pixel`` (F,) gives each row's flat pixel index (H * W
    for padding rows, which weigh 0).

    size: the static number of rows; None counts them (concrete fragments only) and rounds
    up (``padded_size``). Raises if there are more rows than ``size``. Compact a fixed
    raster once, then re-shade it.
    """
    if fragments.pixel is not None:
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
    return eqx.error_if(list_rows(fragments, size), too_many, f"diffgz: more rows than compact(size={size})")


def list_rows(fragments: Fragments, size: int) -> Fragments:
    """``compact``'s rows at a static size, unchecked: rows past ``size`` are left out (the
    caller knows that there are at most ``size``: ``count_rows``)."""
    H, W, K = fragments.tri.shape
    used = _rows_used(fragments)
    n_rows = used.shape[0]  # H * W pixels, or H * W * K slots
    index = kernel.nonzero(used, size, n_rows)

    def take(a, fill):
        per_row = a.reshape(n_rows, 1, *a.shape[3:]) if K > 1 else a.reshape(n_rows, *a.shape[2:])
        return _take_rows(per_row, index, fill)

    pixel = jnp.minimum(index // K, H * W)  # padding rows: H * W
    return Fragments(
        tri=take(fragments.tri, fragments.n_triangles),
        weight=take(fragments.weight, 0),
        bary=take(fragments.bary, 0),
        depth=take(fragments.depth, 1),
        background=jnp.zeros(size, fragments.weight.dtype) if K > 1 else take(fragments.background, 1),
        truncated=fragments.truncated,
        n_triangles=fragments.n_triangles,
        sign_width=fragments.sign_width,
        pixel=pixel.astype(jnp.int32),
        image_shape=(H, W),
        slots=K > 1,
    )


class Bins(eqx.Module):
    """Per-triangle binning (all (T, ...) but ``total``): the implicit (triangle, tile) list.

    Pair p belongs to the triangle whose cumulative tile count ``ends`` first exceeds p; its
    tiles run row by row over ``tile_span`` from ``tile_lo``. Only the pixels of a tile inside
    the triangle's box (``box_lo`` to ``box_hi``) are its fragments: a pixel centre outside
    the box cannot be inside the triangle, and rounding must not say otherwise. Triangles that draw nothing
    (behind the eye, zero area, off screen, not finite) have no tiles.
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


# Edge k is opposite vertex k: it runs from vertex _A[k] to vertex _B[k].
_A = (1, 2, 0)
_B = (2, 0, 1)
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
    finite = functools.reduce(jnp.logical_and, [jnp.isfinite(a[:, k]) for a in (x, y, z) for k in range(3)])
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
    total = ends[-1] if ends.shape[0] else jnp.zeros((), jnp.int32)  # checked by _pair_chunks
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


def _edges(s: Bins, tri):
    """Oriented edge functions of triangles ``tri``, per edge (each (P, 3)).

    Returns (A_c, B_c, xu, yu, orient, A, B): E(px, py) = orient (A_c (px - xu) + B_c (py -
    yu)), positive inside, with (A, B) = orient (A_c, B_c) its gradient. Each edge is first
    set up in a canonical direction (from its endpoint with the smaller (y, x)), so the two
    triangles sharing an edge compute exactly negated values and the top-left rule gives
    every sample on it to exactly one of them.
    """
    X, Y = s.x[tri], s.y[tri]
    xa, ya = X[:, _A], Y[:, _A]
    xb, yb = X[:, _B], Y[:, _B]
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


def _chunk_pairs(s: Bins, start, chunk: int, tile: int) -> Pairs:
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


def _tile_pixels(tile: int):
    """Pixel offsets (dx, dy) inside a tile, row-major, int32."""
    d = jnp.arange(tile, dtype=jnp.int32)
    return jnp.tile(d, tile), jnp.repeat(d, tile)


def select_top(fragments_of, n_chunks, n_pix: int, T: int, K: int, key_range=None, spare=False):
    """Per pixel, the K fragments with the largest key, best first: (n_pix, K) triangle ids.

    fragments_of(i) gives chunk i's fragments (pix, key, tri), flat arrays of one static
    size; pix == n_pix marks a non-fragment. Each (pixel, triangle) occurs at most once.
    n_chunks may be traced. Ties go to the lower triangle index (the earlier triangle).
    Slots with no fragment hold T. Each of the K rounds keeps, per pixel, the best fragment
    below the previous round's, over every chunk: chunk 0 in straight-line code, evaluated
    once for all rounds (most scenes need no other; XLA's CPU code runs several times slower
    inside a loop), the others in a loop whose trip count is traced, evaluated again in
    every round (the cost of soft mode on large scenes). spare: one more round, returned as
    (n_pix,) triangle ids: each pixel's best fragment after the K (T where it had no more).

    key_range: None for exact float keys: a round is two visits, a scatter-max of the key and
    a scatter-min of the triangle among the fragments at that maximum (the hard z-buffer).
    (lo, hi): the keys of live fragments lie in [lo, hi], and they may be quantised: when
    the triangle ids leave at least 16 of an int32's 31 bits, each key becomes
    floor((key - lo) / (hi - lo) * (2^b - 1)) in the upper b bits and the triangle's rank
    from the top in the lower bits, so that a round is one scatter-max; keys closer than
    (hi - lo) / 2^b count as equal.
    """
    tri_bits = max(1, int(T).bit_length())
    key_bits = 31 - tri_bits
    packed = key_range is not None and key_bits >= 16
    if packed:
        lo, hi = key_range
        levels = (1 << key_bits) - 1
        low_mask = (1 << tri_bits) - 1

        def prepare(pix, key, tri):
            q = jnp.floor((key - lo) * (levels / (hi - lo)))
            q = jnp.clip(jnp.where(jnp.isfinite(q), q, 0), 0, levels).astype(jnp.int32)
            # Larger is better in both parts: the key, then the lower triangle index.
            return pix, jnp.where(pix < n_pix, (q << tri_bits) | (low_mask - tri), -1)

    else:

        def prepare(pix, key, tri):
            return pix, key, tri

    # Only what the rounds read is materialised: XLA would recompute it in every scatter.
    def chunk(i):
        return materialized(prepare(*fragments_of(i)))

    first = chunk(0)

    def over_chunks(body, init):
        return jax.lax.fori_loop(1, n_chunks, lambda i, c: body(chunk(i), c), body(first, init))

    rounds = K + 1 if spare else K
    if packed:

        def packed_round(prev):
            def best_below(frags, best):
                pix, p = frags
                if prev is not None:  # unique (pixel, triangle): exactly the winners drop
                    p = jnp.where(p < prev.at[pix].get(mode="fill", fill_value=-1), p, -1)
                return best.at[pix].max(p, mode="drop")

            best = over_chunks(best_below, jnp.full((n_pix,), -1, jnp.int32))
            return best, jnp.where(best >= 0, low_mask - (best & low_mask), T)

        first_round, later_round = packed_round(None), packed_round
    else:

        def exact_round(prev):
            def below(frags):
                pix, key, tri = frags
                if prev is not None:  # (key, -tri) lexicographically below the last winner
                    prev_key, prev_tri = prev
                    pk = prev_key.at[pix].get(mode="fill", fill_value=-jnp.inf)
                    pt = prev_tri.at[pix].get(mode="fill", fill_value=T)
                    pix = jnp.where((key < pk) | ((key == pk) & (tri > pt)), pix, n_pix)
                return pix, key, tri

            def best_key(frags, best):
                pix, key, _ = below(frags)
                return best.at[pix].max(key, mode="drop")

            def best_tri(frags, best):
                pix, key, tri = below(frags)
                at = key == key_max.at[pix].get(mode="fill", fill_value=-jnp.inf)
                return best.at[jnp.where(at, pix, n_pix)].min(tri, mode="drop")

            key_max = over_chunks(best_key, jnp.full((n_pix,), -jnp.inf, first[1].dtype))
            tri = over_chunks(best_tri, jnp.full((n_pix,), T, jnp.int32))
            return (key_max, tri), tri

        first_round, later_round = exact_round(None), exact_round
    # The first round in straight-line code (it filters nothing), the others in a scan:
    # compile time does not grow with K.
    carry, ids = first_round
    _, later = jax.lax.scan(lambda c, _: later_round(c), carry, length=rounds - 1)
    chosen = jnp.concatenate([ids[None], later])  # (rounds, n_pix)
    ids = jnp.moveaxis(chosen[:K], 0, -1)
    return (ids, chosen[K]) if spare else ids


def _pair_chunks(s: Bins, chunk: int):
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


def rasterize_hard(
    screen: Float[Array, "t 3 3"],
    in_front,
    width: int,
    height: int,
    *,
    tile: int = DEFAULT_TILE,
    chunk: int | None = None,
) -> Fragments:
    """Hard-edged rasterization with the course's z-buffer (K = 1 fragment per pixel).

    screen: (T, 3, 3) screen-space vertices (x, y in pixels, z in [0, 1)); in_front: (T,)
    from ``transform.to_screen``. At a discontinuity: a sample exactly on an edge goes to
    the triangle for which that edge is a top or left edge; zero-area triangles and those
    with a vertex behind the eye draw nothing; on equal depth the earlier triangle wins.
    chunk: pairs per loop step (default ``chunk_size``); any value gives the same image.
    """
    T = screen.shape[0]
    dtype = screen.dtype
    if T == 0:
        return no_fragments(width, height, 1, dtype)
    fixed = jax.lax.stop_gradient(screen)  # the choice is discrete; bary carries gradients
    s = bin_triangles(fixed, in_front, width, height, tile)
    chunk = chunk or chunk_size(T, width, height, tile)
    dx, dy = _tile_pixels(tile)
    n_pix = width * height

    def fragments_of(i):
        pairs = _chunk_pairs(s, i * chunk, chunk, tile)
        tri, ox_i, oy_i, live = pairs
        px = ox_i[:, None] + dx
        py = oy_i[:, None] + dy
        fx, fy = px.astype(dtype), py.astype(dtype)
        A_c, B_c, xu, yu, orient, A, B = _edges(s, tri)
        top_left = (A > 0) | ((A == 0) & (B > 0))
        E = edge_values(A_c, B_c, xu, yu, orient, fx, fy)  # (P, 3, tile^2)
        inside = jnp.all(jnp.where(top_left[:, :, None], E >= 0, E > 0), axis=1)
        # Depth from the triangle's plane, as differences from the first vertex: depths are
        # ~0.9 and slivers have tiny areas, so interpolating z itself would cancel
        # catastrophically (wrong winners at the teapot's lid, where slivers fan out).
        X, Y, Z = s.x[tri], s.y[tri], s.z[tri]
        dZ = Z - Z[:, :1]
        area = jnp.abs(s.area2[tri])
        safe_area = jnp.where(area > 0, area, 1)
        zx = jnp.sum(A * dZ, axis=1) / safe_area
        zy = jnp.sum(B * dZ, axis=1) / safe_area
        z = plane_depth(Z[:, :1], zx[:, None], zy[:, None], X[:, :1], Y[:, :1], fx, fy)
        keep = inside & live[:, None] & pairs.in_box(s, px, py) & (z < 1)
        # The z-buffer as a top-1 of -z: the least depth wins, and among equal depths the
        # earliest triangle (the sequential strict-< rule leaves exactly that one).
        pix = jnp.where(keep, py * width + px, n_pix)
        return pix.ravel(), -z.ravel(), jnp.broadcast_to(tri[:, None], pix.shape).ravel()

    def by_jax(_):
        return select_top(fragments_of, _pair_chunks(s, chunk), n_pix, T, 1)[:, 0]

    def by_kernel(s):
        return kernel.zbuffer(fixed, s.area2, in_front, width, height)

    winner = kernel.on_cpu(by_kernel, by_jax, s).reshape(height, width)
    covered = winner < T
    bary = barycentrics(screen, winner, width, height)
    depth = jnp.where(covered, jnp.sum(bary * screen[..., 2][jnp.minimum(winner, T - 1)], axis=-1), 1)
    weight = covered.astype(dtype)
    return Fragments(
        tri=winner[..., None],
        weight=weight[..., None],
        bary=bary[:, :, None, :],
        depth=depth[..., None],
        background=1 - weight,
        truncated=jnp.zeros((), jnp.int32),
        n_triangles=T,
    )


class SoftSelection(eqx.Module):
    """Which K triangles each pixel keeps in soft mode (not differentiable: it only chooses).

    chosen: (H, W, K) triangle ids, best first, T for an empty slot; runner_up: (H, W) the
    best candidate after them (T where there was none), whose key the kept ones fade
    against (``soft_fragments``); valid_tri: (T,) drawn at all; truncated: as in Fragments.
    """

    chosen: Int[Array, "h w k"]
    runner_up: Int[Array, "h w"]
    valid_tri: Array
    truncated: Int[Array, ""]


def select_soft(screen, in_front, width: int, height: int, *, sigma, K: int,
                tile: int = DEFAULT_TILE, chunk: int | None = None) -> SoftSelection:  # fmt: skip
    """Soft-mode binning and candidate choice (``soft`` module docstring).

    Triangles are binned with their bounding boxes grown by sigma * CUTOFF pixels, where
    coverage ends; for each (triangle, tile) pair every pixel's ``selection_key`` is
    computed and the K largest per pixel are kept, and the best after them (the runner-up).
    In float32, keys closer than 3 / 2^16 or less (depending on the number of triangles)
    count as equal (``select_top``); in float64 keys are compared exactly.
    """
    T = screen.shape[0]
    dtype = screen.dtype
    fixed = jax.lax.stop_gradient(screen)
    reach = jax.lax.stop_gradient(soft.CUTOFF * sigma)
    s = bin_triangles(fixed, in_front, width, height, tile, grow=reach)
    chunk = chunk or chunk_size(T, width, height, tile)
    # The triangle set-up once per triangle; each chunk gathers its pairs' rows.
    setup = soft.triangles(*(_vertices(fixed[..., c]) for c in range(3)))
    near, far = soft.depth_range(fixed, s.valid)
    dx, dy = _tile_pixels(tile)
    n_pix = width * height

    def fragments_of(i):
        pairs = _chunk_pairs(s, i * chunk, chunk, tile)
        tri, ox_i, oy_i, live = pairs
        # Each pair's set-up gathered once: XLA would otherwise redo the gathers for every
        # pixel of the tile.
        pair = materialized(jax.tree_util.tree_map(lambda a: a[tri][:, None], setup))
        px, py = ox_i[:, None] + dx, oy_i[:, None] + dy
        d, _, z, ok = soft.soft_terms(pair, px.astype(dtype), py.astype(dtype))
        key = soft.selection_key(d, soft.inverse_depth(z, near, far), sigma)
        keep = live[:, None] & ok & (d > -reach) & pairs.in_box(s, px, py) & (z >= 0) & (z < 1)
        pix = jnp.where(keep, py * width + px, n_pix)
        return pix.ravel(), key.ravel(), jnp.broadcast_to(tri[:, None], pix.shape).ravel()

    # Keys are quantised (``select_top``) in float32 only: in float64 the kept candidates
    # are exactly those of largest key, so that their fade (``soft_fragments``) is exact.
    key_range = soft.KEY_RANGE if dtype == jnp.float32 else None

    def by_jax(*_):
        return select_top(fragments_of, _pair_chunks(s, chunk), n_pix, T, K, key_range=key_range, spare=True)

    def by_kernel(s, setup, near, far, sigma, reach):
        best = kernel.soft_candidates(s, setup, near, far, sigma, reach, K, width, height)
        return best[:, :K], best[:, K]

    chosen, runner_up = kernel.on_cpu(by_kernel, by_jax, s, setup, near, far, jax.lax.stop_gradient(sigma), reach)
    truncated = jnp.sum(runner_up < T).astype(jnp.int32)
    return SoftSelection(chosen.reshape(height, width, K), runner_up.reshape(height, width), s.valid, truncated)


def _vertices(a):
    """The columns a[:, 0], a[:, 1], a[:, 2] of a (T, 3) array."""
    return a[:, 0], a[:, 1], a[:, 2]


def soft_fragments(screen, selection: SoftSelection, sigma, gamma) -> Fragments:
    """Differentiable soft fragments (H, W, K) of the chosen triangles.

    Each kept candidate's coverage is faded by its key's margin over the runner-up's
    (``soft.fade``), so that a candidate leaves or enters the K kept at weight 0. The work
    runs with the K candidates on the leading axis (contiguous arrays for XLA's CPU loops);
    the result has them last.
    """
    T = screen.shape[0]
    dtype = screen.dtype
    height, width, K = selection.chosen.shape
    tri = jnp.moveaxis(selection.chosen, -1, 0)  # (K, H, W)
    py, px = jnp.meshgrid(jnp.arange(height), jnp.arange(width), indexing="ij")
    px, py = px.astype(dtype), py.astype(dtype)
    reach = jax.lax.stop_gradient(soft.CUTOFF * sigma)
    near, far = soft.depth_range(screen, selection.valid_tri)

    def terms(tri):
        t = jnp.minimum(tri, T - 1)
        setup = soft.triangles(*([col[t] for col in _vertices(screen[..., c])] for c in range(3)))
        # The gradient of every set-up field once into memory (``safe.materialized_gradient``).
        d, bary, z, ok = soft.soft_terms(materialized_gradient(setup), px, py)
        valid = (tri < T) & selection.valid_tri[t] & ok & (d > -reach)
        return d, bary, z, valid

    d, bary, z, valid = terms(tri)
    # Materialised: aggregate reads each candidate's terms in every pair it forms, and z'
    # must be computed once (``soft.aggregate``).
    d, z, z_prime = materialized((d, z, soft.inverse_depth(z, near, far)))

    def runner_up_key(runner_up):
        d_next, _, z_next, valid_next = terms(runner_up)
        return jnp.where(valid_next, soft.selection_key(d_next, soft.inverse_depth(z_next, near, far), sigma), 0)

    # Only where some pixel had more than K candidates (elsewhere no candidate fades).
    key_next = jax.lax.cond(selection.truncated > 0, runner_up_key, lambda r: jnp.zeros(r.shape, dtype),
                            selection.runner_up)  # fmt: skip
    # The coverage and keys into memory: the fade amplifies the keys' rounding (by up to
    # 1.5 / FADE, or 1.5 / (DEPTH_FADE gamma) between full layers), which should not depend
    # on how XLA fuses the rest of the program.
    covered = jnp.where(valid, soft.coverage(d, sigma), 0)
    covered, *keys = materialized((covered, soft.key_of_coverage(covered, z_prime), key_next))
    faded = soft.fade(*keys, covered, gamma)
    # The weights into memory too: fused into shading, their rounding (amplified by 1 / gamma)
    # would depend on what the caller does with the image.
    weight, background = materialized(soft.aggregate(covered, z_prime, gamma, faded))

    def last(a):  # (K, ...) to (..., K)
        return jnp.moveaxis(a, 0, -1)

    bary = jnp.stack(bary, axis=-1)  # (K, ..., 3)
    return Fragments(
        tri=last(jnp.where(valid, tri, T)),
        weight=last(weight),
        bary=jnp.moveaxis(jnp.where(valid[..., None], bary, 0), 0, -2),
        depth=last(jnp.where(valid, z, 1)),
        background=background,
        truncated=selection.truncated,
        n_triangles=T,
        sign_width=jnp.asarray(soft.SIGN_WIDTH * gamma, dtype),
    )


def rasterize_soft(screen, in_front, width: int, height: int, *, sigma, gamma, K: int,
                   tile: int = DEFAULT_TILE, chunk: int | None = None) -> Fragments:  # fmt: skip
    """Soft-coverage rasterization: K dense fragments per pixel (``select_soft``, then
    ``soft_fragments`` evaluates the chosen K differentiably)."""
    if screen.shape[0] == 0:
        return no_fragments(width, height, K, screen.dtype)
    selection = select_soft(screen, in_front, width, height, sigma=sigma, K=K, tile=tile, chunk=chunk)
    return soft_fragments(screen, selection, sigma, gamma)


def barycentrics(screen, tri, width: int, height: int):
    """Screen-space barycentrics (H, W, 3) of triangle ``tri[y, x]`` at each pixel centre.

    b_k = E_k(p) / (2 area), with E_k the edge function of the edge opposite vertex k:
    the weights of the plane-equation interpolation (HW2's z, HW4's colours and normals).
    Where tri is T (no triangle) or the triangle has zero area the weights are 0.
    """
    T = screen.shape[0]
    t = jnp.minimum(tri, T - 1)
    V = screen[t]  # (H, W, 3, 3)
    x, y = V[..., 0], V[..., 1]
    py, px = jnp.meshgrid(
        jnp.arange(height, dtype=screen.dtype), jnp.arange(width, dtype=screen.dtype), indexing="ij"
    )
    xa, ya = x[..., _A], y[..., _A]
    xb, yb = x[..., _B], y[..., _B]
    E = (xb - xa) * (py[..., None] - ya) - (yb - ya) * (px[..., None] - xa)
    area2 = (x[..., 1] - x[..., 0]) * (y[..., 2] - y[..., 0]) - (x[..., 2] - x[..., 0]) * (
        y[..., 1] - y[..., 0]
    )
    ok = (tri < T) & (area2 != 0)
    return jnp.where(ok[..., None], E / jnp.where(ok, area2, 1)[..., None], 0)
