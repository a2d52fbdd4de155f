"""Rasterization: screen-space triangles to fragments.

Hard mode (SPEC.md, Rasterization): pixel centres at integer (x, y), (0, 0) upper-left;
a pixel is covered when the three edge functions agree in sign (either winding), with a
top-left rule for samples exactly on an edge; a z-buffer starting at MAXINT (here 1.0)
keeps a fragment when its z is strictly less, so on equal z the earlier triangle wins.

Cost grows with what is on screen, not with pixels x triangles: each triangle is binned
into the square tiles its pixel bounding box touches, and only those (triangle, tile)
pairs are evaluated. The pairs live in a static-size list (``capacity``) so that shapes
stay fixed under jit; pairs past the capacity are counted in ``Fragments.overflow``, never
dropped silently (``render`` raises on overflow).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from . import soft
from .safe import materialized, materialized_gradient

DEFAULT_TILE = 4


class Fragments(eqx.Module):
    """What rasterization hands to shading: K candidate fragments per pixel.

    tri:        (H, W, K) int32 triangle index; T (one past the last) where there is none.
    weight:     (H, W, K) how much each fragment contributes to the pixel (hard: 0 or 1).
    bary:       (H, W, K, 3) screen-space barycentrics: the plane-equation interpolation
                weights of the triangle's three vertices at the pixel centre.
    depth:      (H, W, K) normalised screen z of the fragment, in [0, 1).
    background: (H, W) weight of the background colour (hard: 1 where nothing is drawn).
    overflow:   () int32 number of (triangle, tile) pairs that did not fit the capacity.
    truncated:  () int32 number of pixels that had more than K candidate fragments, of which
                only the K of largest ``soft.selection_key`` were kept (soft mode; 0 in
                hard mode).
    """

    tri: Int[Array, "h w k"]
    weight: Float[Array, "h w k"]
    bary: Float[Array, "h w k 3"]
    depth: Float[Array, "h w k"]
    background: Float[Array, "h w"]
    overflow: Int[Array, ""]
    truncated: Int[Array, ""]
    pixel: Int[Array, "f"] | None = None
    image_shape: tuple | None = eqx.field(static=True, default=None)
    slots: bool = eqx.field(static=True, default=False)


def _take_rows(flat, index, fill):
    """Rows ``index`` of ``flat`` (n, ...), where ``index`` == n marks a padding row: fill."""
    n = flat.shape[0]
    rows = flat[jnp.minimum(index, n - 1)]
    pad = (index == n).reshape(-1, *([1] * (rows.ndim - 1)))
    return jnp.where(pad, fill, rows)


def to_slots(fragments: Fragments, size: int) -> Fragments:
    """Compact fragments (F, K) as one row per occupied slot (size, 1), ``slots=True``.

    A soft pixel keeps K candidates but often fills fewer; shading the occupied slots only
    costs what is there. Each row's ``pixel`` may repeat; composition adds the rows into
    their pixels as C_bg + sum_k w_k (C_k - C_bg) (equal to the row form, since the weights
    and the background weight sum to 1), so the background weight is implied.
    """
    F, K = fragments.tri.shape
    T = jnp.max(fragments.tri)  # empty slots hold T, the largest id present
    occupied = (fragments.weight > 0).reshape(-1)
    (index,) = jnp.nonzero(occupied, size=size, fill_value=F * K)

    def take(a, fill):
        return _take_rows(a.reshape(F * K, 1, *a.shape[2:]), index, fill)

    n_pix = fragments.image_shape[0] * fragments.image_shape[1]
    out = Fragments(
        tri=take(fragments.tri, T),
        weight=take(fragments.weight, 0),
        bary=take(fragments.bary, 0),
        depth=take(fragments.depth, 1),
        background=jnp.zeros(size, fragments.weight.dtype),
        overflow=fragments.overflow,
        truncated=fragments.truncated,
        pixel=_take_rows(jnp.repeat(fragments.pixel, K), index, n_pix).astype(jnp.int32),
        image_shape=fragments.image_shape,
        slots=True,
    )
    return eqx.error_if(out, jnp.sum(occupied) > size, f"diffgz: more occupied slots than {size}")


def compact(fragments: Fragments, size: int | None = None) -> Fragments:
    """The same fragments, listed for the pixels that have any (rows (F, K, ...)).

    Shading costs what is on screen, not what the image holds: the teapot covers a quarter
    of its 256 x 256 image. ``pixel`` (F,) gives each row's flat pixel index (H * W for
    padding rows, which weigh 0); ``shade`` scatters the rows into an image of
    ``image_shape`` whose other pixels are the background. size: the static number of rows;
    None counts them (concrete fragments only) and rounds up (``default_capacity``). Raises if
    more pixels have fragments than ``size``. Compact a fixed raster once, then re-shade.
    """
    if fragments.pixel is not None:
        return fragments
    if size is None:
        if isinstance(fragments.weight, jax.core.Tracer):
            raise ValueError("compact() under jit needs a static size=")
        size = default_capacity(int(_count_used(fragments)))
    return _compact(fragments, size)


def _used_pixels(fragments: Fragments):
    return (jnp.any(fragments.weight > 0, axis=-1) | (fragments.background < 1)).reshape(-1)


@eqx.filter_jit
def _count_used(fragments: Fragments):
    return jnp.sum(_used_pixels(fragments))


@eqx.filter_jit
def _compact(fragments: Fragments, size: int) -> Fragments:
    H, W = fragments.background.shape
    used = _used_pixels(fragments)
    n_pix = H * W
    (rows,) = jnp.nonzero(used, size=size, fill_value=n_pix)

    def take(a, fill):
        return _take_rows(a.reshape(n_pix, *a.shape[2:]), rows, fill)

    out = Fragments(
        tri=take(fragments.tri, jnp.max(fragments.tri)),
        weight=take(fragments.weight, 0),
        bary=take(fragments.bary, 0),
        depth=take(fragments.depth, 1),
        background=take(fragments.background, 1),
        overflow=fragments.overflow,
        truncated=fragments.truncated,
        pixel=rows.astype(jnp.int32),
        image_shape=(H, W),
    )
    return eqx.error_if(out, jnp.sum(used) > size, f"diffgz: more pixels with fragments than compact(size={size})")


class _Setup(eqx.Module):
    """Per-triangle rasterization set-up (all (T, ...))."""

    x: Array  # (T, 3) screen x of the vertices
    y: Array
    z: Array
    area2: Array  # (T,) twice the signed screen area
    valid: Array  # (T,) drawn at all: in front, not degenerate, touches the image
    tile_lo: Array  # (T, 2) first tile (tx, ty) of the pixel bounding box
    tile_span: Array  # (T, 2) number of tiles in x and y
    n_tiles: Array  # (T,) tiles touched (0 for invalid triangles)


# Edge k is opposite vertex k: it runs from vertex _A[k] to vertex _B[k].
_A = (1, 2, 0)
_B = (2, 0, 1)


def _setup(screen, in_front, width, height, tile, grow=0.0) -> _Setup:
    """grow: pixels by which the bounding boxes grow (soft coverage reaches outside)."""
    x, y, z = screen[..., 0], screen[..., 1], screen[..., 2]
    area2 = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    # Pixel centres that can be inside: ceil(min) .. floor(max), clipped to the image.
    lo_x = jnp.maximum(jnp.ceil(jnp.min(x, axis=1) - grow), 0)
    hi_x = jnp.minimum(jnp.floor(jnp.max(x, axis=1) + grow), width - 1)
    lo_y = jnp.maximum(jnp.ceil(jnp.min(y, axis=1) - grow), 0)
    hi_y = jnp.minimum(jnp.floor(jnp.max(y, axis=1) + grow), height - 1)
    finite = jnp.all(jnp.isfinite(screen), axis=(1, 2))
    # Zero-area triangles cover nothing: their edge functions vanish everywhere.
    valid = in_front & finite & (area2 != 0) & (lo_x <= hi_x) & (lo_y <= hi_y)
    # Clip before the integer cast so that huge coordinates cannot overflow it.
    lo = jnp.stack([jnp.clip(lo_x, 0, width - 1), jnp.clip(lo_y, 0, height - 1)], -1)
    hi = jnp.stack([jnp.clip(hi_x, 0, width - 1), jnp.clip(hi_y, 0, height - 1)], -1)
    tile_lo = (lo // tile).astype(jnp.int32)
    tile_span = (hi // tile).astype(jnp.int32) - tile_lo + 1
    n_tiles = jnp.where(valid, tile_span[:, 0] * tile_span[:, 1], 0)
    return _Setup(x, y, z, area2, valid, tile_lo, tile_span, n_tiles)


def count_pairs(screen, in_front, width: int, height: int, tile: int = DEFAULT_TILE, grow=0.0):
    """Number of (triangle, tile) pairs the rasterizer will evaluate."""
    return jnp.sum(_setup(screen, in_front, width, height, tile, grow).n_tiles)


def default_capacity(n: int) -> int:
    """A static size for n items: the next of 256, 288, 320, ... 448, 512, 576, ... (a power
    of two times 1 to 1.875 in eighths), so that similar scenes share one compiled program
    while at most 1/8 of the size is padding."""
    n = max(256, int(n))
    step = 1 << max(0, n.bit_length() - 4)  # an eighth of the power of two below n
    return -(-n // step) * step


def _edges(s: _Setup, tri, ox, oy):
    """Oriented edge functions of triangles ``tri`` relative to tile origins (ox, oy).

    Returns (A, B, E0): E(px, py) = E0 + A (px - ox) + B (py - oy), positive inside, for
    each of the 3 edges. Each edge is first evaluated in a canonical direction (from its
    endpoint with the smaller (y, x)), so the two triangles sharing an edge compute exactly
    negated values and the top-left rule gives every sample on it to exactly one of them.
    """
    X, Y = s.x[tri], s.y[tri]
    xa, ya = X[:, _A], Y[:, _A]
    xb, yb = X[:, _B], Y[:, _B]
    swap = (ya > yb) | ((ya == yb) & (xa > xb))
    xu, yu = jnp.where(swap, xb, xa), jnp.where(swap, yb, ya)
    xv, yv = jnp.where(swap, xa, xb), jnp.where(swap, ya, yb)
    A_c = yu - yv
    B_c = xv - xu
    E0_c = A_c * (ox[:, None] - xu) + B_c * (oy[:, None] - yu)
    orient = jnp.sign(s.area2[tri])[:, None] * jnp.where(swap, -1, 1).astype(X.dtype)
    return A_c * orient, B_c * orient, E0_c * orient


def _pairs(s: _Setup, capacity: int, tile: int):
    """The (triangle, tile) pair list: triangle index, tile origin, live flag, overflow."""
    ends = jnp.cumsum(s.n_tiles)
    total = ends[-1]
    p = jnp.arange(capacity, dtype=jnp.int32)
    # Pair p belongs to the triangle whose cumulative tile count first exceeds p.
    tri = jnp.minimum(jnp.searchsorted(ends, p, side="right"), s.x.shape[0] - 1)
    tri = tri.astype(jnp.int32)
    q = p - (ends[tri] - s.n_tiles[tri])
    span_x = s.tile_span[tri, 0]
    tx = s.tile_lo[tri, 0] + q % span_x
    ty = s.tile_lo[tri, 1] + q // span_x
    live = p < total
    overflow = jnp.maximum(total - capacity, 0).astype(jnp.int32)
    return tri, tx * tile, ty * tile, live, overflow


def _tile_pixels(tile: int, dtype):
    """Pixel offsets (dx, dy) inside a tile, row-major, as int32 and as floats."""
    d = jnp.arange(tile, dtype=jnp.int32)
    dx, dy = jnp.tile(d, tile), jnp.repeat(d, tile)
    return dx, dy, dx.astype(dtype), dy.astype(dtype)


def select_top(pix, key, tri, n_pix: int, T: int, K: int, key_range=None):
    """Per pixel, the K fragments with the largest key, best first: (n_pix, K) triangle ids.

    pix: flat pixel index of each fragment (n_pix: dropped); key: its priority; tri: its
    triangle. Ties go to the lower triangle index (the earlier triangle). Slots with no
    fragment hold T.

    key_range: None for exact float keys: each round is one scatter-max of the key and one
    scatter-min of the triangle among the fragments at that maximum (the hard z-buffer).
    (lo, hi): the keys of live fragments lie in [lo, hi], and they may be quantised: when
    the triangle ids leave at least 16 of an int32's 31 bits, each key becomes
    floor((key - lo) / (hi - lo) * (2^b - 1)) in the upper b bits and the triangle's rank
    from the top in the lower bits, so that each round is one scatter-max (half the
    scatters); keys closer than (hi - lo) / 2^b count as equal.
    """
    pix, key, tri = pix.ravel(), key.ravel(), tri.ravel()
    tri_bits = max(1, int(T).bit_length())
    key_bits = 31 - tri_bits
    if key_range is not None and key_bits >= 16:
        return _select_top_packed(pix, key, tri, n_pix, T, K, key_range, tri_bits, key_bits)
    low = -float("inf")
    chosen = []
    taken = jnp.zeros(pix.shape, bool)  # the fragment's triangle is already in its pixel's list
    for k in range(K):  # K is static and small
        candidate = (pix < n_pix) & ~taken
        target = jnp.where(candidate, pix, n_pix)
        best = jnp.full((n_pix,), low, key.dtype).at[target].max(jnp.where(candidate, key, low), mode="drop")
        at_best = candidate & (key == best.at[target].get(mode="fill", fill_value=low))
        winner = jnp.full((n_pix,), T, jnp.int32).at[jnp.where(at_best, pix, n_pix)].min(tri, mode="drop")
        chosen.append(winner)
        if k + 1 < K:
            taken = taken | (tri == winner.at[pix].get(mode="fill", fill_value=T))
    return jnp.stack(chosen, axis=-1)


def _select_top_packed(pix, key, tri, n_pix, T, K, key_range, tri_bits, key_bits):
    lo, hi = key_range
    levels = (1 << key_bits) - 1
    low_mask = (1 << tri_bits) - 1
    q = jnp.floor((key - lo) * (levels / (hi - lo)))
    q = jnp.clip(jnp.where(jnp.isfinite(q), q, 0), 0, levels).astype(jnp.int32)
    # Larger is better in both parts: the key, then the lower triangle index. -1: no fragment.
    packed = jnp.where(pix < n_pix, (q << tri_bits) | (low_mask - tri), -1)
    chosen = []
    for k in range(K):  # K is static and small
        best = jnp.full((n_pix,), -1, jnp.int32).at[pix].max(packed, mode="drop")
        chosen.append(jnp.where(best >= 0, low_mask - (best & low_mask), T))
        if k + 1 < K:  # each fragment is unique (pixel, triangle), so exactly the winner drops
            packed = jnp.where(packed == best.at[pix].get(mode="fill", fill_value=-1), -1, packed)
    return jnp.stack(chosen, axis=-1)


def rasterize_hard(
    screen: Float[Array, "t 3 3"],
    in_front,
    width: int,
    height: int,
    *,
    capacity: int,
    tile: int = DEFAULT_TILE,
) -> Fragments:
    """Hard-edged rasterization with the course's z-buffer (K = 1 fragment per pixel).

    screen: (T, 3, 3) screen-space vertices (x, y in pixels, z in [0, 1)); in_front: (T,)
    from ``transform.to_screen``. At a discontinuity: a sample exactly on an edge goes to
    the triangle for which that edge is a top or left edge; zero-area triangles and those
    with a vertex behind the eye draw nothing; on equal depth the earlier triangle wins.
    """
    T = screen.shape[0]
    dtype = screen.dtype
    s = _setup(screen, in_front, width, height, tile)
    tri, ox_i, oy_i, live, overflow = _pairs(s, capacity, tile)
    ox, oy = ox_i.astype(dtype), oy_i.astype(dtype)
    A, B, E0 = _edges(s, tri, ox, oy)
    top_left = (A > 0) | ((A == 0) & (B > 0))

    # Depth plane of each pair's triangle, relative to the tile origin. It interpolates
    # depth differences from the first vertex: depths are ~0.9 and slivers have tiny areas,
    # so interpolating z itself would cancel catastrophically (wrong winners at the teapot's
    # lid, where slivers fan out).
    Z = s.z[tri]
    dZ = Z - Z[:, :1]
    area = jnp.abs(s.area2[tri])
    safe_area = jnp.where(area > 0, area, 1)
    zx = jnp.sum(A * dZ, axis=1) / safe_area
    zy = jnp.sum(B * dZ, axis=1) / safe_area
    z0 = Z[:, 0] + jnp.sum(E0 * dZ, axis=1) / safe_area

    dx, dy, fdx, fdy = _tile_pixels(tile, dtype)
    E = E0[:, :, None] + A[:, :, None] * fdx + B[:, :, None] * fdy  # (P, 3, tile^2)
    inside = jnp.all(jnp.where(top_left[:, :, None], E >= 0, E > 0), axis=1)
    z = z0[:, None] + zx[:, None] * fdx + zy[:, None] * fdy
    px = ox_i[:, None] + dx
    py = oy_i[:, None] + dy
    keep = inside & live[:, None] & (px < width) & (py < height) & (z < 1)
    n_pix = width * height
    # Only what the key needs is materialised: XLA would recompute it in every scatter.
    z = materialized(jnp.where(keep, z, jnp.inf))
    pix = jnp.where(z < jnp.inf, py * width + px, n_pix)

    # The z-buffer: the least depth wins, and among equal depths the earliest triangle
    # (the sequential strict-< rule leaves exactly that one).
    tri_px = jnp.broadcast_to(tri[:, None], pix.shape)
    winner = select_top(pix, -z, tri_px, n_pix, T, 1).reshape(height, width)

    covered = winner < T
    bary = barycentrics(screen, winner, width, height)
    depth = jnp.where(covered, jnp.sum(bary * s.z[jnp.minimum(winner, T - 1)], axis=-1), 1)
    weight = covered.astype(dtype)
    return Fragments(
        tri=winner[..., None],
        weight=weight[..., None],
        bary=bary[:, :, None, :],
        depth=depth[..., None],
        background=1 - weight,
        overflow=overflow,
        truncated=jnp.zeros((), jnp.int32),
    )


class SoftSelection(eqx.Module):
    """Which K triangles each pixel keeps in soft mode (not differentiable: it only chooses).

    chosen: (H, W, K) triangle ids, best first, T for an empty slot; valid_tri: (T,) drawn at
    all; overflow, truncated: as in Fragments.
    """

    chosen: Int[Array, "h w k"]
    valid_tri: Array
    overflow: Int[Array, ""]
    truncated: Int[Array, ""]


def select_soft(screen, in_front, width: int, height: int, *, sigma, K: int, capacity: int,
                tile: int = DEFAULT_TILE) -> SoftSelection:  # fmt: skip
    """Soft-mode binning and candidate choice (``soft`` module docstring).

    Triangles are binned with their bounding boxes grown by sigma * CUTOFF pixels, where
    coverage ends; for each (triangle, tile) pair every pixel's ``selection_key`` is
    computed and the K largest per pixel are kept (keys closer than 3 / 2^16 or less,
    depending on the number of triangles, count as equal: ``select_top``).
    """
    T = screen.shape[0]
    dtype = screen.dtype
    fixed = jax.lax.stop_gradient(screen)
    reach = jax.lax.stop_gradient(soft.CUTOFF * sigma)
    s = _setup(fixed, in_front, width, height, tile, grow=reach)
    tri, ox_i, oy_i, live, overflow = _pairs(s, capacity, tile)
    # Each pair's triangle set-up, gathered once: XLA would otherwise redo the gathers and
    # divisions for every pixel of the tile.
    setup = soft.triangles(*(_vertices(fixed[..., c]) for c in range(3)))
    pair = materialized(jax.tree_util.tree_map(lambda a: a[tri][:, None], setup))
    dx, dy, fdx, fdy = _tile_pixels(tile, dtype)
    px, py = ox_i[:, None] + dx, oy_i[:, None] + dy
    d, _, z, ok = soft.soft_terms(pair, px.astype(dtype), py.astype(dtype))
    near, far = soft.depth_range(fixed, s.valid)
    key = soft.selection_key(d, soft.inverse_depth(z, near, far), sigma)
    keep = live[:, None] & ok & (d > -reach) & (px < width) & (py < height) & (z >= 0) & (z < 1)
    n_pix = width * height
    key = materialized(jnp.where(keep, key, -jnp.inf))
    pix = jnp.where(key > -jnp.inf, py * width + px, n_pix)
    tri_px = jnp.broadcast_to(tri[:, None], pix.shape)
    chosen = select_top(pix, key, tri_px, n_pix, T, K, key_range=soft.KEY_RANGE).reshape(height, width, K)
    candidates = jnp.zeros((n_pix,), jnp.int32).at[pix.ravel()].add(1, mode="drop")
    truncated = jnp.sum(candidates > K).astype(jnp.int32)
    return SoftSelection(chosen, s.valid, overflow, truncated)


def _vertices(a):
    """The columns a[:, 0], a[:, 1], a[:, 2] of a (T, 3) array."""
    return a[:, 0], a[:, 1], a[:, 2]


def soft_fragments(screen, selection: SoftSelection, sigma, gamma, rows=None) -> Fragments:
    """Differentiable soft fragments of the chosen triangles.

    rows: None for dense fragments (H, W, K); or (F,) flat pixel indices (H * W for padding)
    for compact ones, evaluated at those pixels only. The work runs with the K candidates on
    the leading axis (contiguous arrays for XLA's CPU loops); the result has them last.
    """
    T = screen.shape[0]
    dtype = screen.dtype
    height, width, K = selection.chosen.shape
    if rows is None:
        tri = jnp.moveaxis(selection.chosen, -1, 0)  # (K, H, W)
        py, px = jnp.meshgrid(jnp.arange(height), jnp.arange(width), indexing="ij")
    else:
        n_pix = height * width
        flat = selection.chosen.reshape(n_pix, K)[jnp.minimum(rows, n_pix - 1)]
        tri = jnp.where((rows < n_pix)[:, None], flat, T).T  # (K, F)
        py, px = rows // width, rows % width
    t = jnp.minimum(tri, T - 1)
    setup = soft.triangles(*([col[t] for col in _vertices(screen[..., c])] for c in range(3)))
    # The gradient of every set-up field once into memory (``safe.materialized_gradient``).
    setup = materialized_gradient(setup)
    d, bary, z, ok = soft.soft_terms(setup, px.astype(dtype), py.astype(dtype))
    reach = jax.lax.stop_gradient(soft.CUTOFF * sigma)
    valid = (tri < T) & selection.valid_tri[t] & ok & (d > -reach)
    near, far = soft.depth_range(screen, selection.valid_tri)
    # Materialised: aggregate reads each candidate's terms in every pair it forms, and z'
    # must be computed once (``soft.aggregate``).
    d, z, z_prime = materialized((d, z, soft.inverse_depth(z, near, far)))
    weight, background = soft.aggregate(d, z_prime, valid, sigma, gamma)

    def last(a):  # (K, ...) to (..., K)
        return jnp.moveaxis(a, 0, -1)

    bary = jnp.stack(bary, axis=-1)  # (K, ..., 3)
    return Fragments(
        tri=last(jnp.where(valid, tri, T)),
        weight=last(weight),
        bary=jnp.moveaxis(jnp.where(valid[..., None], bary, 0), 0, -2),
        depth=last(jnp.where(valid, z, 1)),
        background=background,
        overflow=selection.overflow,
        truncated=selection.truncated,
        pixel=None if rows is None else rows.astype(jnp.int32),
        image_shape=None if rows is None else (height, width),
    )


def rasterize_soft(screen, in_front, width: int, height: int, *, sigma, gamma, K: int,
                   capacity: int, tile: int = DEFAULT_TILE) -> Fragments:  # fmt: skip
    """Soft-coverage rasterization: K dense fragments per pixel (``select_soft``, then
    ``soft_fragments`` evaluates the chosen K differentiably)."""
    selection = select_soft(screen, in_front, width, height, sigma=sigma, K=K, capacity=capacity, tile=tile)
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
