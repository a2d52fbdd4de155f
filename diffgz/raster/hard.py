"""Hard-edged rasterization, the course's (SPEC.md, Rasterization): pixel centres at
integer (x, y), (0, 0) upper-left; a pixel is covered when the three edge functions agree in
sign (either winding), with a top-left rule for samples exactly on an edge; a z-buffer
starting at MAXINT (here 1.0) keeps a fragment when its z is strictly less, so on equal z
the earlier triangle wins.

Which triangle a pixel keeps is discrete and needs no gradient (a CPU kernel or the
pure-JAX top-1); the barycentrics and depths are then evaluated differentiably from the
triangle ids, as nvdiffrast does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import kernel
from .binning import (
    DEFAULT_TILE,
    EDGE_END,
    EDGE_START,
    bin_triangles,
    chunk_pairs,
    chunk_size,
    edge_values,
    oriented_edges,
    pair_chunks,
    plane_depth,
    tile_pixels,
)
from .fragments import Fragments, no_fragments
from .topk import select_top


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
    dx, dy = tile_pixels(tile)
    n_pix = width * height

    def fragments_of(i):
        pairs = chunk_pairs(s, i * chunk, chunk, tile)
        tri, ox_i, oy_i, live = pairs
        px = ox_i[:, None] + dx
        py = oy_i[:, None] + dy
        fx, fy = px.astype(dtype), py.astype(dtype)
        A_c, B_c, xu, yu, orient, A, B = oriented_edges(s, tri)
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
        return select_top(fragments_of, pair_chunks(s, chunk), n_pix, T, 1)[:, 0]

    def by_kernel(s):
        return kernel.zbuffer(fixed, s.area2, in_front, width, height)

    winner = kernel.on_cpu(by_kernel, by_jax, s).reshape(height, width)
    covered = winner < T
    bary = barycentrics(screen, winner, width, height)
    z = screen[..., 2][jnp.minimum(winner, T - 1)]
    depth = jnp.where(covered, jnp.sum(bary * z, axis=-1), 1)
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


def barycentrics(screen, tri, width: int, height: int):
    """Screen-space barycentrics (H, W, 3) of triangle ``tri[y, x]`` at each pixel centre.

    b_k = E_k(p) / (2 area), with E_k the edge function of the edge opposite vertex k:
    the weights of the plane-equation interpolation (HW2's z, HW4's colours and normals).
    Where tri is T (no triangle) or the triangle has zero area the weights are 0.
    """
    T = screen.shape[0]
    t = jnp.minimum(tri, T - 1)
    V = screen[t]  # (H, W, 3, 3)
    # Coordinates and vertices by jnp.unstack, not indexing (``interpolate_channels``).
    x, y, _ = jnp.unstack(V, axis=-1)
    (x0, x1, x2), (y0, y1, y2) = jnp.unstack(x, axis=-1), jnp.unstack(y, axis=-1)
    py, px = jnp.meshgrid(
        jnp.arange(height, dtype=screen.dtype), jnp.arange(width, dtype=screen.dtype), indexing="ij"
    )
    xa, ya = x[..., EDGE_START], y[..., EDGE_START]
    xb, yb = x[..., EDGE_END], y[..., EDGE_END]
    E = (xb - xa) * (py[..., None] - ya) - (yb - ya) * (px[..., None] - xa)
    area2 = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    ok = (tri < T) & (area2 != 0)
    return jnp.where(ok[..., None], E / jnp.where(ok, area2, 1)[..., None], 0)
