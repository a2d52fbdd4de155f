"""Compiled CPU kernels for the rasterizer's discrete steps: which triangle each pixel keeps
(the hard z-buffer) and which K candidates (soft mode), and the listing of drawn rows.

These steps need no gradient (their inputs pass ``stop_gradient``), so they may run outside
XLA: here as Numba loops behind ``jax.pure_callback`` that visit each (triangle, pixel) pair
once, in triangle order, keeping a running z-buffer or a running top-K per pixel. XLA's CPU
code cannot do that: a scatter into the image runs several times slower than a loop, and a
top-K needs K + 1 passes over the pairs. The kernels reproduce the pure-JAX path
(``raster.select_top``) exactly: the same edge functions, depths and keys, evaluated in the
same order and precision, and the same tie rule (the earlier triangle).

``lax.platform_dependent`` picks them on the CPU only; other platforms (a GPU) run the
pure-JAX path, which is also what runs where Numba is not installed, or with the
environment variable DIFFGZ_KERNEL=jax (tests compare the two). Under ``vmap`` the callback
runs once per batch element; sharded inputs are gathered to one device for it.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np

from .soft import KEY_RANGE

try:  # Numba is a dependency, but the renderer works (more slowly) without it
    import numba
except ImportError:  # pragma: no cover - exercised by DIFFGZ_KERNEL=jax instead
    numba = None

available = numba is not None and os.environ.get("DIFFGZ_KERNEL", "auto") != "jax"


def on_cpu(kernel_call, jax_call, *args):
    """kernel_call(*args) where the program runs on the CPU and a kernel is available, else
    jax_call(*args): both must return the same shapes and dtypes."""
    if not available:
        return jax_call(*args)
    return jax.lax.platform_dependent(*args, cpu=kernel_call, default=jax_call)


def _callback(fn, result, *args):
    return jax.pure_callback(fn, result, *args, vmap_method="sequential")


if numba is not None:
    # error_model="numpy": IEEE division (inf, nan) as in XLA, never a ZeroDivisionError.
    _jit = numba.njit(cache=True, nogil=True, error_model="numpy")

    @_jit
    def _canonical_edge(xa, ya, xb, yb):
        # The edge from its endpoint with the smaller (y, x), as raster._edges: the two
        # triangles sharing an edge then compute exactly negated values.
        if ya > yb or (ya == yb and xa > xb):
            return xb, yb, xa, ya, True
        return xa, ya, xb, yb, False

    @_jit
    def _edge(x, y, t, a, b, negative):
        """Edge a -> b of triangle t as raster._edges sets it up: the canonical (A, B) and
        start point, whether the orientation flips them, and the top-left rule."""
        xu, yu, xv, yv, swap = _canonical_edge(x[t, a], y[t, a], x[t, b], y[t, b])
        Ac, Bc = yu - yv, xv - xu
        flip = negative != swap  # orient = sign(area2) * (swap ? -1 : 1)
        A = -Ac if flip else Ac
        B = -Bc if flip else Bc
        return Ac, Bc, xu, yu, flip, A, B, A > 0 or (A == 0 and B > 0)

    @_jit
    def _origin(Ac, Bc, xu, yu, flip, ox, oy):
        e = Ac * (ox - xu) + Bc * (oy - yu)
        return -e if flip else e

    @_jit
    def _passes(e, top_left):
        return e > 0 or (e == 0 and top_left)

    @_jit
    def _zbuffer(x, y, z, area2, n_tiles, box_lo, box_hi, offsets, tile, width, height, winner):
        """raster.rasterize_hard's fragments, one triangle at a time: winner (H * W,) int32
        gets the triangle of least depth (strictly less: the earlier one on equal depth).
        offsets[i] is i in the coordinates' dtype, so that every operation stays in it."""
        one = offsets[1]
        zbuf = np.empty(width * height, x.dtype)
        zbuf[:] = one
        for t in range(x.shape[0]):
            if n_tiles[t] == 0:
                continue
            negative = area2[t] < 0
            # Edge k is opposite vertex k: from vertex k + 1 to vertex k + 2.
            Ac0, Bc0, xu0, yu0, f0, A0, B0, tl0 = _edge(x, y, t, 1, 2, negative)
            Ac1, Bc1, xu1, yu1, f1, A1, B1, tl1 = _edge(x, y, t, 2, 0, negative)
            Ac2, Bc2, xu2, yu2, f2, A2, B2, tl2 = _edge(x, y, t, 0, 1, negative)
            dZ1, dZ2 = z[t, 1] - z[t, 0], z[t, 2] - z[t, 0]
            area = abs(area2[t])
            safe_area = area if area > 0 else one
            zx = (A1 * dZ1 + A2 * dZ2) / safe_area
            zy = (B1 * dZ1 + B2 * dZ2) / safe_area
            x_lo, y_lo, x_hi, y_hi = box_lo[t, 0], box_lo[t, 1], box_hi[t, 0], box_hi[t, 1]
            for ty in range(y_lo // tile, y_hi // tile + 1):
                oy = offsets[ty * tile]
                for tx in range(x_lo // tile, x_hi // tile + 1):
                    ox = offsets[tx * tile]
                    E0 = _origin(Ac0, Bc0, xu0, yu0, f0, ox, oy)
                    E1 = _origin(Ac1, Bc1, xu1, yu1, f1, ox, oy)
                    E2 = _origin(Ac2, Bc2, xu2, yu2, f2, ox, oy)
                    z0 = z[t, 0] + (E1 * dZ1 + E2 * dZ2) / safe_area
                    for py in range(max(y_lo, ty * tile), min(y_hi + 1, ty * tile + tile)):
                        fdy = offsets[py - ty * tile]
                        for px in range(max(x_lo, tx * tile), min(x_hi + 1, tx * tile + tile)):
                            fdx = offsets[px - tx * tile]
                            if (_passes(E0 + A0 * fdx + B0 * fdy, tl0)
                                    and _passes(E1 + A1 * fdx + B1 * fdy, tl1)
                                    and _passes(E2 + A2 * fdx + B2 * fdy, tl2)):  # fmt: skip
                                zp = z0 + zx * fdx + zy * fdy
                                pix = py * width + px
                                if zp < zbuf[pix]:
                                    zbuf[pix] = zp
                                    winner[pix] = t

    @_jit
    def _soft_edge(xa, ya, ex, ey, inv_length2, inv_area2, px, py, zero, one):
        """One edge's terms of soft.soft_terms: (barycentric, squared distance to the edge)."""
        rx, ry = px - xa, py - ya
        bary = (ex * ry - ey * rx) * inv_area2
        u = min(max((rx * ex + ry * ey) * inv_length2, zero), one)
        qx, qy = rx - u * ex, ry - u * ey
        return bary, qx * qx + qy * qy

    @_jit
    def _soft_select(xa, ya, ex, ey, inv_length2, inv_area2, z, ok, n_tiles, box_lo, box_hi,
                     offsets, width, height, near, far, sigma, reach, lo, scale, levels,
                     packed, best_tri):  # fmt: skip
        """raster.select_soft's candidates, one triangle at a time: best_tri (H * W, K + 1)
        gets, per pixel, the K + 1 triangles of largest selection key, best first (keys
        quantised as select_top packs them when ``packed``; ties to the earlier one). The
        terms are soft.soft_terms, soft.inverse_depth and soft.selection_key, written out."""
        zero, one, two = offsets[0], offsets[1], offsets[2]
        c6, c15, c10 = offsets[6], offsets[15], offsets[10]
        n_pix, slots = best_tri.shape
        best = np.full((n_pix, slots), -np.inf)
        span = far - near
        span = span if span > 0 else one
        for t in range(n_tiles.shape[0]):
            if n_tiles[t] == 0 or not ok[t]:
                continue
            xa0, xa1, xa2 = xa[0, t], xa[1, t], xa[2, t]
            ya0, ya1, ya2 = ya[0, t], ya[1, t], ya[2, t]
            ex0, ex1, ex2 = ex[0, t], ex[1, t], ex[2, t]
            ey0, ey1, ey2 = ey[0, t], ey[1, t], ey[2, t]
            il0, il1, il2 = inv_length2[0, t], inv_length2[1, t], inv_length2[2, t]
            ia = inv_area2[t]
            z0, dz1, dz2 = z[0, t], z[1, t] - z[0, t], z[2, t] - z[0, t]
            for py in range(box_lo[t, 1], box_hi[t, 1] + 1):
                fy = offsets[py]
                for px in range(box_lo[t, 0], box_hi[t, 0] + 1):
                    fx = offsets[px]
                    b0, s0 = _soft_edge(xa0, ya0, ex0, ey0, il0, ia, fx, fy, zero, one)
                    b1, s1 = _soft_edge(xa1, ya1, ex1, ey1, il1, ia, fx, fy, zero, one)
                    b2, s2 = _soft_edge(xa2, ya2, ex2, ey2, il2, ia, fx, fy, zero, one)
                    m = min(min(s0, s1), s2)
                    dist = np.sqrt(m) if m > 0 else zero
                    d = dist if (b0 > 0 and b1 > 0 and b2 > 0) else -dist
                    if not d > -reach:
                        continue
                    c0, c1, c2 = max(b0, zero), max(b1, zero), max(b2, zero)
                    total = c0 + c1 + c2
                    inv_total = one / (total if total > 0 else one)
                    zp = z0 + (c1 * inv_total) * dz1 + (c2 * inv_total) * dz2
                    if not (zp >= 0 and zp < 1):
                        continue
                    u = min(max((one + d / sigma) / two, zero), one)
                    key = two * (u * u * u * (u * (c6 * u - c15) + c10)) + (far - zp) / span
                    if packed:  # select_top's packing: a quantised key
                        q = np.floor((key - lo) * scale)
                        score = float(min(max(q, 0), levels)) if np.isfinite(q) else 0.0
                    else:
                        score = float(key)
                    pix = py * width + px
                    if score <= best[pix, slots - 1]:
                        continue
                    k = slots - 1
                    while k > 0 and score > best[pix, k - 1]:
                        best[pix, k] = best[pix, k - 1]
                        best_tri[pix, k] = best_tri[pix, k - 1]
                        k -= 1
                    best[pix, k] = score
                    best_tri[pix, k] = t


def zbuffer(bins, width: int, height: int, tile: int):
    """The hard z-buffer's winners (H * W,) int32 (T where nothing is drawn) of binned
    triangles (``raster.Bins``), as ``raster.rasterize_hard``'s pure-JAX path finds them."""
    T = bins.x.shape[0]
    size = max(width, height) + tile

    def run(*args):
        x = args[0]
        winner = np.full(width * height, T, np.int32)
        offsets = np.arange(size, dtype=x.dtype)
        _zbuffer(*(np.ascontiguousarray(a) for a in args), offsets, tile, width, height, winner)
        return winner

    result = jax.ShapeDtypeStruct((width * height,), jnp.int32)
    return _callback(run, result, bins.x, bins.y, bins.z, bins.area2, bins.n_tiles, bins.box_lo, bins.box_hi)


def soft_candidates(bins, setup, near, far, sigma, reach, K: int, width: int, height: int):
    """Per pixel, the K + 1 candidates of largest ``soft.selection_key`` (H * W, K + 1) int32,
    best first (T for an empty slot), as ``raster.select_soft``'s pure-JAX path keeps them
    (``select_top`` with ``key_range=soft.KEY_RANGE``)."""
    T = bins.x.shape[0]
    tri_bits = max(1, T.bit_length())
    key_bits = 31 - tri_bits
    packed = key_bits >= 16
    levels = (1 << key_bits) - 1 if packed else 0
    lo, hi = KEY_RANGE
    scale = levels / (hi - lo)
    size = max(width, height, 16)

    def run(xa, ya, ex, ey, inv_length2, inv_area2, z, ok, n_tiles, box_lo, box_hi, near, far, sigma, reach):
        dtype = np.asarray(xa).dtype
        f = lambda a: np.ascontiguousarray(a)  # noqa: E731
        best_tri = np.full((width * height, K + 1), T, np.int32)
        _soft_select(f(xa), f(ya), f(ex), f(ey), f(inv_length2), f(inv_area2), f(z), f(ok), f(n_tiles),
                     f(box_lo), f(box_hi), np.arange(size, dtype=dtype), width, height,
                     dtype.type(near), dtype.type(far), dtype.type(sigma), dtype.type(reach),
                     dtype.type(lo), dtype.type(scale), levels, packed, best_tri)  # fmt: skip
        return best_tri

    stack = jnp.stack  # the set-up's per-edge tuples as (3, T) arrays
    args = (stack(setup.xa), stack(setup.ya), stack(setup.ex), stack(setup.ey), stack(setup.inv_length2),
            setup.inv_area2, stack(setup.z), setup.ok, bins.n_tiles, bins.box_lo, bins.box_hi,
            near, far, sigma, reach)  # fmt: skip
    result = jax.ShapeDtypeStruct((width * height, K + 1), jnp.int32)
    return _callback(run, result, *args)


def nonzero(mask, size: int, fill: int):
    """``jnp.nonzero(mask, size=size, fill_value=fill)[0]`` of a flat bool mask, int32: on the
    CPU a NumPy call (XLA's CPU code lists them several times more slowly, by a cumulative
    sum and a scatter)."""

    def by_numpy(m):
        index = np.flatnonzero(np.asarray(m))[:size].astype(np.int32)
        return np.concatenate([index, np.full(size - index.size, fill, np.int32)])

    def by_jax(m):
        return jnp.nonzero(m, size=size, fill_value=fill)[0].astype(jnp.int32)

    result = jax.ShapeDtypeStruct((size,), jnp.int32)
    return on_cpu(lambda m: _callback(by_numpy, result, m), by_jax, mask)
