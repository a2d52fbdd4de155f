"""Compiled CPU kernels for the rasterizer's discrete steps: which triangle each pixel keeps
(the hard z-buffer) and which K candidates (soft mode), and the listing of drawn rows.

These steps need no gradient (their inputs pass ``stop_gradient``), so they may run outside
XLA: here as Numba loops, called by XLA through its typed FFI (``jax.ffi.ffi_call`` of a
Numba ``cfunc`` that reads XLA's call frame), that visit each (triangle, pixel) pair once,
in triangle order, keeping a running z-buffer or a running top-K per pixel. XLA's CPU
code cannot do that: a scatter into the image runs several times slower than a loop, and a
top-K needs K + 1 passes over the pairs. The kernels reproduce the pure-JAX path
(``topk.select_top``): the same edge functions, depths and keys, written in the same order
and precision, and the same tie rule (the earlier triangle). The hard winners come out
the same; soft keys may round differently (XLA's CPU code contracts some products and sums
into fused multiply-adds, as it does in the hard barycentrics), so that two candidates
whose float32 keys lie within a quantum of each other can come out in either order (two
pixels of pot4.p and of pot4.g at K = 4, whose images are the same; tests/test_kernel.py).

``lax.platform_dependent`` picks them on the CPU only; other platforms (a GPU) run the
pure-JAX path, which is also what runs where Numba is not installed, or with the
environment variable DIFFGZ_KERNEL=jax (tests compare the two). Under ``vmap`` a kernel
runs once per batch element; sharded inputs are gathered to one device for it.

Why the FFI and not ``jax.pure_callback``: a program holding a Python callback can never be
kept in JAX's persistent compilation cache, and each call takes the GIL and a round trip
through Python. An FFI call names a target registered in this process (when it is first
traced: ``_target``), so the program is cached like any other, and the kernel runs on XLA's
thread with no Python. The call frame's layout is XLA's C API (``xla/ffi/api/c_api.h``,
shipped with jaxlib; its version is read from that header). Where the header is missing,
the kernels are off and the pure-JAX path runs.
"""

from __future__ import annotations

import ctypes
import functools
import os
import re

import jax
import jax.numpy as jnp
import numpy as np

from .coverage import KEY_RANGE
from .topk import packed_levels

try:  # Numba is a dependency, but the renderer works (more slowly) without it
    import numba
    import numba.extending
except ImportError:  # pragma: no cover - exercised by DIFFGZ_KERNEL=jax instead
    numba = None

available = numba is not None and os.environ.get("DIFFGZ_KERNEL", "auto") != "jax"


def on_cpu(kernel_call, jax_call, *args):
    """kernel_call(*args) where the program runs on the CPU and a kernel is available, else
    jax_call(*args): both must return the same shapes and dtypes.

    Where JAX has only CPU devices, no program can run elsewhere, so the kernel is called
    directly and the pure-JAX branch is not traced (that halves the time to trace a render);
    elsewhere ``lax.platform_dependent`` chooses when the program is lowered."""
    if not available:
        return jax_call(*args)
    if _cpu_only():
        return kernel_call(*args)
    return jax.lax.platform_dependent(*args, cpu=kernel_call, default=jax_call)


@functools.cache
def _cpu_only() -> bool:
    return all(d.platform == "cpu" for d in jax.devices())


def _ffi_version():
    """(major, minor) of XLA's FFI C API as the installed jaxlib's header defines it."""
    try:
        with open(os.path.join(jax.ffi.include_dir(), "xla", "ffi", "api", "c_api.h")) as f:
            text = f.read()
        return tuple(
            int(re.search(rf"#define XLA_FFI_API_{part} (\d+)", text).group(1))
            for part in ("MAJOR", "MINOR")
        )
    except (OSError, AttributeError):
        return None


_VERSION = _ffi_version() if available else None
available = available and _VERSION is not None


if available:
    # error_model="numpy": IEEE division (inf, nan) as in XLA, never a ZeroDivisionError.
    _jit = numba.njit(cache=True, nogil=True, error_model="numpy")
    # Boxes wider than this many columns have each row narrowed by ``_row_span``; in
    # narrower ones every pixel of the box is tested (the same winners).
    NARROW_FROM = 8

    @_jit
    def _canonical_edge(xa, ya, xb, yb):
        # The edge from its endpoint with the smaller (y, x), as binning.oriented_edges: the two
        # triangles sharing an edge then compute exactly negated values.
        if ya > yb or (ya == yb and xa > xb):
            return xb, yb, xa, ya, True
        return xa, ya, xb, yb, False

    @_jit
    def _edge(x, y, t, a, b, negative):
        """Edge a -> b of triangle t as binning.oriented_edges sets it up: the canonical (A, B) and
        start point, whether the orientation flips them, and the top-left rule."""
        xu, yu, xv, yv, swap = _canonical_edge(x[t, a], y[t, a], x[t, b], y[t, b])
        Ac, Bc = yu - yv, xv - xu
        flip = negative != swap  # orient = sign(area2) * (swap ? -1 : 1)
        A = -Ac if flip else Ac
        B = -Bc if flip else Bc
        return Ac, Bc, xu, yu, flip, A, B, A > 0 or (A == 0 and B > 0)

    @_jit
    def _passes(e, top_left):
        return e > 0 or (e == 0 and top_left)

    @_jit
    def _span_bound(A, B, xu, yu, c, py, lo, hi):
        """[lo, hi] narrowed to row py's pixels px where A (px - xu) + B (py - yu) >= -c,
        worked out in float64."""
        a, b = float(A), float(B)
        if not abs(a) > 0:
            return lo, hi
        bound = float(xu) - b * (float(py) - float(yu)) / a
        if bound != bound:  # nan
            return lo, hi
        if a > 0:
            return max(lo, bound - c / a), hi
        return lo, min(hi, bound - c / a)

    @_jit
    def _row_span(edges, py, x_lo, x_hi):
        """[first, last]: the pixels of row py inside [x_lo, x_hi] where every edge (A, B,
        xu, yu, c) has A (px - xu) + B (py - yu) >= -c (last < first when there is none).
        The kernels pass a c that makes this a conservative bound: the exact test is still
        made at every pixel kept, so the bound only skips pixels that would fail it."""
        lo, hi = float(x_lo), float(x_hi)
        for A, B, xu, yu, c in edges:
            lo, hi = _span_bound(A, B, xu, yu, c, py, lo, hi)
        if not lo <= hi:
            return 0, -1
        return int(np.ceil(lo)), int(np.floor(hi))

    @_jit
    def _slack(A, B, pixels, size):
        """c for ``_row_span``: ``pixels`` pixels along the row (the edge's own margin), plus
        ``size`` times |A| + |B| for the rounding of the exact test."""
        a, b = abs(float(A)), abs(float(B))
        return pixels * a + size * (a + b)

    @_jit
    def _coordinate_size(x, y, t, width, height):
        """1e-4 of the size of triangle t's coordinates: the rounding of an edge function at
        a pixel is some ulps of that, far below it."""
        size = float(width + height)
        for k in range(3):
            size += abs(float(x[k, t])) + abs(float(y[k, t]))
        return 1e-4 * size

    @_jit
    def _zbuffer(x, y, z, area2, valid, box_lo, box_hi, offsets, width, height, winner):
        """hard.rasterize_hard's fragments, one triangle at a time: winner (H * W,) int32
        gets the triangle of least depth (strictly less: the earlier one on equal depth).
        offsets: ``_offsets`` (offsets[i] is i in the coordinates' dtype). valid and the boxes:
        ``_hard_boxes``.

        Each row of a box wider than NARROW_FROM columns is walked only over the pixels that
        a float64 bound lets through (``_row_span``); every pixel left is tested as the
        pure-JAX path tests it (``binning.edge_values``, ``binning.plane_depth``), in the
        coordinates' dtype."""
        one = offsets[1]
        zbuf = np.empty(width * height, x.dtype)
        zbuf[:] = one
        for t in range(x.shape[0]):
            if not valid[t]:
                continue
            negative = area2[t] < 0
            # Edge k is opposite vertex k: from vertex k + 1 to vertex k + 2.
            Ac0, Bc0, xu0, yu0, f0, A0, B0, tl0 = _edge(x, y, t, 1, 2, negative)
            Ac1, Bc1, xu1, yu1, f1, A1, B1, tl1 = _edge(x, y, t, 2, 0, negative)
            Ac2, Bc2, xu2, yu2, f2, A2, B2, tl2 = _edge(x, y, t, 0, 1, negative)
            s0, s1, s2 = (-one if f0 else one), (-one if f1 else one), (-one if f2 else one)
            x0, y0, z0 = x[t, 0], y[t, 0], z[t, 0]
            dZ1, dZ2 = z[t, 1] - z0, z[t, 2] - z0
            area = abs(area2[t])
            safe_area = area if area > 0 else one
            zx = (A1 * dZ1 + A2 * dZ2) / safe_area
            zy = (B1 * dZ1 + B2 * dZ2) / safe_area
            x_lo, y_lo, x_hi, y_hi = box_lo[t, 0], box_lo[t, 1], box_hi[t, 0], box_hi[t, 1]
            # Rows walked where the edges can pass, with a pixel to spare (``_row_span``);
            # a box of a few columns is walked whole (the bound would cost more than it saves).
            narrow = x_hi - x_lo >= NARROW_FROM
            size = _coordinate_size(x.T, y.T, t, width, height) if narrow else 0.0
            edges = (
                (A0, B0, xu0, yu0, _slack(A0, B0, 1.0, size)),
                (A1, B1, xu1, yu1, _slack(A1, B1, 1.0, size)),
                (A2, B2, xu2, yu2, _slack(A2, B2, 1.0, size)),
            )
            for py in range(y_lo, y_hi + 1):
                first, last = _row_span(edges, py, x_lo, x_hi) if narrow else (x_lo, x_hi)
                fy = offsets[py]
                r0, r1, r2 = Bc0 * (fy - yu0), Bc1 * (fy - yu1), Bc2 * (fy - yu2)
                z_row = z0 + zy * (fy - y0)
                for px in range(first, last + 1):
                    fx = offsets[px]
                    if (
                        _passes((Ac0 * (fx - xu0) + r0) * s0, tl0)
                        and _passes((Ac1 * (fx - xu1) + r1) * s1, tl1)
                        and _passes((Ac2 * (fx - xu2) + r2) * s2, tl2)
                    ):
                        zp = z_row + zx * (fx - x0)
                        pix = py * width + px
                        if zp < zbuf[pix]:
                            zbuf[pix] = zp
                            winner[pix] = t

    @_jit
    def _soft_bary(xa, ya, ex, ey, inv_area2, px, py):
        """One edge's barycentric in coverage.soft_terms (positive inside)."""
        return (ex * (py - ya) - ey * (px - xa)) * inv_area2

    @_jit
    def _soft_distance2(xa, ya, ex, ey, inv_length2, px, py, zero, one):
        """The squared distance from (px, py) to one edge, as coverage.soft_terms computes it."""
        rx, ry = px - xa, py - ya
        u = min(max((rx * ex + ry * ey) * inv_length2, zero), one)
        qx, qy = rx - u * ex, ry - u * ey
        return qx * qx + qy * qy

    @_jit
    def _line_scale(ex, ey, inv_area2):
        """1 / (|inv_area2| |edge|): a barycentric times this is the distance to the edge's
        line (0 for a zero-length edge: never taken as far from it)."""
        length = np.sqrt(float(ex) * float(ex) + float(ey) * float(ey))
        scale = abs(float(inv_area2)) * length
        return 1.0 / scale if scale > 0 else 0.0

    @_jit
    def _soft_line(xa, ya, ex, ey, sign, reach, size):
        """An edge's line for ``_row_span``: passed where its signed distance (positive
        inside) is above -(reach + 1) pixels, up to rounding."""
        A, B = -ey * sign, ex * sign
        length = np.sqrt(float(ex) * float(ex) + float(ey) * float(ey))
        return A, B, xa, ya, (float(reach) + 1.0) * length + size * (abs(float(A)) + abs(float(B)))

    @_jit
    def _soft_select(
        xa,
        ya,
        ex,
        ey,
        inv_length2,
        inv_area2,
        z,
        ok,
        n_tiles,
        box_lo,
        box_hi,
        offsets,
        width,
        height,
        near,
        far,
        sigma,
        reach,
        lo,
        scale,
        levels,
        packed,
        best_tri,
    ):
        """soft.select_soft's candidates, one triangle at a time: best_tri (H * W, K + 1)
        gets, per pixel, the K + 1 triangles of largest selection key, best first (keys
        quantised as select_top packs them when ``packed``; ties to the earlier one). The
        terms are coverage.soft_terms, coverage.inverse_depth and coverage.selection_key,
        written out."""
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
            # Rows walked only where no edge's line is more than reach (and a pixel to
            # spare) outside: beyond, the distance to the triangle is more than reach.
            # Edge k's line function, positive inside: sign (ex (py - ya) - ey (px - xa)).
            size = _coordinate_size(xa, ya, t, width, height)
            sign = one if ia > 0 else -one
            # Pixels deeper inside than sigma (and a rounding margin) have coverage 1: there
            # the distance need not be computed. The distance to the boundary inside is the
            # least distance to the edges' lines, a barycentric times h.
            h0, h1, h2 = (
                _line_scale(ex0, ey0, ia),
                _line_scale(ex1, ey1, ia),
                _line_scale(ex2, ey2, ia),
            )
            deep = float(sigma) + size
            edges = (
                _soft_line(xa0, ya0, ex0, ey0, sign, reach, size),
                _soft_line(xa1, ya1, ex1, ey1, sign, reach, size),
                _soft_line(xa2, ya2, ex2, ey2, sign, reach, size),
            )
            for py in range(box_lo[t, 1], box_hi[t, 1] + 1):
                fy = offsets[py]
                first, last = _row_span(edges, py, box_lo[t, 0], box_hi[t, 0])
                for px in range(first, last + 1):
                    fx = offsets[px]
                    b0 = _soft_bary(xa0, ya0, ex0, ey0, ia, fx, fy)
                    b1 = _soft_bary(xa1, ya1, ex1, ey1, ia, fx, fy)
                    b2 = _soft_bary(xa2, ya2, ex2, ey2, ia, fx, fy)
                    if b0 * h0 > deep and b1 * h1 > deep and b2 * h2 > deep:
                        u = one  # d >= sigma: the coverage is 1, whatever d's rounding
                    else:
                        m = min(
                            min(
                                _soft_distance2(xa0, ya0, ex0, ey0, il0, fx, fy, zero, one),
                                _soft_distance2(xa1, ya1, ex1, ey1, il1, fx, fy, zero, one),
                            ),
                            _soft_distance2(xa2, ya2, ex2, ey2, il2, fx, fy, zero, one),
                        )
                        dist = np.sqrt(m) if m > 0 else zero
                        d = dist if (b0 > 0 and b1 > 0 and b2 > 0) else -dist
                        if not d > -reach:
                            continue
                        u = min(max((one + d / sigma) / two, zero), one)
                    c0, c1, c2 = max(b0, zero), max(b1, zero), max(b2, zero)
                    total = c0 + c1 + c2
                    inv_total = one / (total if total > 0 else one)
                    zp = z0 + (c1 * inv_total) * dz1 + (c2 * inv_total) * dz2
                    if not (zp >= 0 and zp < 1):
                        continue
                    key = (u * u * u * (u * (c6 * u - c15) + c10)) * (two + (far - zp) / span)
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

    # ---- The FFI entry points: XLA's call frame read as int64 words (x86-64 and AArch64
    # layout of xla/ffi/api/c_api.h). Args' buffer table is word 9, results' word 14; a buffer
    # (XLA_FFI_Buffer) has its data at word 3, rank at 4, dims at 5.
    _ARGS, _RETS = 9, 14
    _I32, _I64, _U8 = np.int32(0), np.int64(0), np.uint8(0)
    _MAJOR, _MINOR = _VERSION

    @numba.extending.intrinsic
    def _pointer(typingctx, address, like):
        """An int64 address as a pointer to values of like's type."""
        pointer = numba.types.CPointer(like)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(pointer))

        return pointer(numba.types.int64, like), codegen

    @_jit
    def _buffer(frame, table, i, like):
        """Argument (table _ARGS) or result (_RETS) i as a flat array of like's type."""
        buffer = _pointer(_pointer(frame[table], _I64)[i], _I64)
        dims = _pointer(buffer[5], _I64)
        size = 1
        for d in range(buffer[4]):
            size *= dims[d]
        return numba.carray(_pointer(buffer[3], like), (size,))

    @_jit
    def _metadata(frame):
        """Whether this call is XLA's metadata query (a frame with an extension), answered
        with the API version the handler was built for."""
        extension = frame[1]
        if extension == 0:
            return False
        if _pointer(extension, _I32)[2] == 1:  # XLA_FFI_Extension_Metadata
            metadata = _pointer(_pointer(extension, _I64)[3], _I32)
            metadata[6], metadata[7], metadata[8] = _MAJOR, _MINOR, 0  # version, no traits
        return True

    @_jit
    def _offsets(width, height, like):
        """0, 1, 2, ... in like's type: the pixel coordinates of a width x height image, and
        the small constants the kernels read from it (up to offsets[15]), so that every
        operation stays in that type. At least 16 long, whatever the image (a 1 x 1 image's
        z-buffer once read its 1 from past the end)."""
        n = max(width, height, 16)
        out = np.full(n, like)  # like's type
        for i in range(n):
            out[i] = i
        return out

    @_jit
    def _hard_boxes(x, y, z, area2, in_front, width, height):
        """binning.bin_triangles' box of pixel centres (box_lo, box_hi (T, 2) int32) and
        whether each triangle is drawn at all (valid (T,) int32), from the screen-space
        vertices: the same min, max, ceil, floor and clips, which round nothing."""
        T = x.shape[0]
        valid = np.zeros(T, np.int32)
        box_lo = np.zeros((T, 2), np.int32)
        box_hi = np.zeros((T, 2), np.int32)
        for t in range(T):
            finite = True
            for k in range(3):
                finite = (
                    finite
                    and np.isfinite(x[t, k])
                    and np.isfinite(y[t, k])
                    and np.isfinite(z[t, k])
                )
            if not (in_front[t] and finite and area2[t] != 0):
                continue
            lo_x = max(np.ceil(min(x[t, 0], x[t, 1], x[t, 2])), 0.0)
            hi_x = min(np.floor(max(x[t, 0], x[t, 1], x[t, 2])), width - 1.0)
            lo_y = max(np.ceil(min(y[t, 0], y[t, 1], y[t, 2])), 0.0)
            hi_y = min(np.floor(max(y[t, 0], y[t, 1], y[t, 2])), height - 1.0)
            if lo_x <= hi_x and lo_y <= hi_y:
                valid[t] = 1
                box_lo[t, 0], box_lo[t, 1] = int(lo_x), int(lo_y)
                box_hi[t, 0], box_hi[t, 1] = int(hi_x), int(hi_y)
        return valid, box_lo, box_hi

    @_jit
    def _zbuffer_call(frame, like):
        if _metadata(frame):
            return 0
        screen = _buffer(frame, _ARGS, 0, like)
        T = screen.size // 9
        screen = screen.reshape((T, 3, 3))
        x, y, z = screen[:, :, 0], screen[:, :, 1], screen[:, :, 2]
        area2 = _buffer(frame, _ARGS, 1, like)
        width, height = _buffer(frame, _ARGS, 3, _I32)
        winner = _buffer(frame, _RETS, 0, _I32)
        winner[:] = T
        valid, box_lo, box_hi = _hard_boxes(
            x, y, z, area2, _buffer(frame, _ARGS, 2, _I32), width, height
        )
        _zbuffer(
            x,
            y,
            z,
            area2,
            valid,
            box_lo,
            box_hi,
            _offsets(width, height, like),
            width,
            height,
            winner,
        )
        return 0

    @_jit
    def _soft_call(frame, like):
        if _metadata(frame):
            return 0
        inv_area2 = _buffer(frame, _ARGS, 5, like)
        T = inv_area2.size
        edges = [_buffer(frame, _ARGS, i, like).reshape((3, T)) for i in range(5)]
        z = _buffer(frame, _ARGS, 6, like).reshape((3, T))
        near, far, sigma, reach, lo, scale = _buffer(frame, _ARGS, 11, like)
        width, height, levels, packed = _buffer(frame, _ARGS, 12, _I32)
        out = _buffer(frame, _RETS, 0, _I32)
        best_tri = out.reshape((width * height, out.size // (width * height)))
        best_tri[:] = T
        _soft_select(
            edges[0],
            edges[1],
            edges[2],
            edges[3],
            edges[4],
            inv_area2,
            z,
            _buffer(frame, _ARGS, 7, _I32),
            _buffer(frame, _ARGS, 8, _I32),
            _buffer(frame, _ARGS, 9, _I32).reshape((T, 2)),
            _buffer(frame, _ARGS, 10, _I32).reshape((T, 2)),
            _offsets(width, height, like),
            width,
            height,
            near,
            far,
            sigma,
            reach,
            lo,
            scale,
            levels,
            packed != 0,
            best_tri,
        )
        return 0

    @_jit
    def _nonzero_call(frame):
        if _metadata(frame):
            return 0
        mask = _buffer(frame, _ARGS, 0, _U8)
        out = _buffer(frame, _RETS, 0, _I32)
        n = 0
        for i in range(mask.size):
            if mask[i] != 0 and n < out.size:
                out[n] = i
                n += 1
        out[n:] = _buffer(frame, _ARGS, 1, _I32)[0]
        return 0

    # The handlers (XLA_FFI_Handler: a null XLA_FFI_Error* is success), compiled and
    # registered on first use (``_target``).
    def _zbuffer_f32(frame):
        return _zbuffer_call(frame, np.float32(0))

    def _zbuffer_f64(frame):
        return _zbuffer_call(frame, np.float64(0))

    def _soft_f32(frame):
        return _soft_call(frame, np.float32(0))

    def _soft_f64(frame):
        return _soft_call(frame, np.float64(0))

    def _nonzero_any(frame):
        return _nonzero_call(frame)

    _HANDLERS = {"zbuffer_f32": _zbuffer_f32, "zbuffer_f64": _zbuffer_f64, "soft_f32": _soft_f32,
                 "soft_f64": _soft_f64, "nonzero_any": _nonzero_any}  # fmt: skip


_CAPSULE = ctypes.PYFUNCTYPE(ctypes.py_object, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_void_p)


def _target(kind: str, dtype=None) -> str:
    """The FFI target of handler ``kind`` for coordinates of ``dtype``, compiled (or loaded
    from Numba's cache) and registered with XLA the first time it is asked for."""
    if dtype is None:
        return _register(f"{kind}_any")
    dtype = np.dtype(dtype)
    return _register(f"{kind}_{dtype.kind}{dtype.itemsize * 8}")


@functools.cache
def _register(key: str) -> str:
    handler = numba.cfunc(
        numba.types.intp(numba.types.CPointer(numba.types.int64)), cache=True, error_model="numpy"
    )(_HANDLERS[key])
    new_capsule = _CAPSULE(("PyCapsule_New", ctypes.pythonapi))
    capsule = new_capsule(handler.address, b"xla._CUSTOM_CALL_TARGET", None)
    _LIVE[key] = handler  # the compiled code must outlive every program that calls it
    name = PREFIX + key
    jax.ffi.register_ffi_target(name, capsule, platform="cpu")
    return name


_LIVE = {}  # key: the handler registered for it
PREFIX = "diffgz_"  # of every FFI target's name


def target_names() -> list[str]:
    """The names of every FFI target this module can register (none without the kernels)."""
    return [PREFIX + key for key in _HANDLERS] if available else []


def registered() -> list[str]:
    """The names of the FFI targets registered so far in this process."""
    return [PREFIX + key for key in sorted(_LIVE)]


def register(name: str) -> None:
    """Register the FFI target ``name`` (one of ``target_names()``), as tracing would: for
    a program read back from disk (``diffgz.programs``) that calls it."""
    _register(name.removeprefix(PREFIX))


def _call(name, result, *args):
    return jax.ffi.ffi_call(name, result, vmap_method="sequential")(*args)


def zbuffer(screen, area2, in_front, width: int, height: int):
    """The hard z-buffer's winners (H * W,) int32 (T where nothing is drawn) of screen-space
    triangles (T, 3, 3) with twice their signed areas (``binning.Bins.area2``), as
    ``hard.rasterize_hard``'s pure-JAX path finds them. The kernel bins the triangles
    itself (``_hard_boxes``): reading the screen once costs less than XLA's slices of it."""
    result = jax.ShapeDtypeStruct((width * height,), jnp.int32)
    sizes = np.array([width, height], np.int32)
    return _call(
        _target("zbuffer", screen.dtype), result, screen, area2, in_front.astype(jnp.int32), sizes
    )


def soft_candidates(bins, setup, near, far, sigma, reach, K: int, width: int, height: int):
    """Per pixel, the K + 1 candidates of largest ``coverage.selection_key`` (H * W, K + 1) int32,
    best first (T for an empty slot), as ``soft.select_soft``'s pure-JAX path keeps them
    (``select_top`` with ``key_range=coverage.KEY_RANGE``)."""
    T = bins.x.shape[0]
    levels = packed_levels(T) if bins.x.dtype == jnp.float32 else 0  # as soft.select_soft
    packed = levels > 0
    lo, hi = KEY_RANGE
    scale = levels / (hi - lo)
    dtype = bins.x.dtype
    i32 = lambda a: a.astype(jnp.int32)  # noqa: E731
    stack = jnp.stack  # the set-up's per-edge tuples as (3, T) arrays
    numbers = jnp.stack(
        [jnp.asarray(v).astype(dtype) for v in (near, far, sigma, reach, lo, scale)]
    )
    sizes = np.array([width, height, levels, packed], np.int32)
    args = (
        stack(setup.xa),
        stack(setup.ya),
        stack(setup.ex),
        stack(setup.ey),
        stack(setup.inv_length2),
        setup.inv_area2,
        stack(setup.z),
        i32(setup.ok),
        i32(bins.n_tiles),
        i32(bins.box_lo),
        i32(bins.box_hi),
        numbers,
        sizes,
    )
    result = jax.ShapeDtypeStruct((width * height, K + 1), jnp.int32)
    return _call(_target("soft", dtype), result, *args)


def nonzero(mask, size: int, fill: int):
    """``jnp.nonzero(mask, size=size, fill_value=fill)[0]`` of a flat bool mask, int32: on the
    CPU a kernel loop (XLA's CPU code lists them several times more slowly, by a cumulative
    sum and a scatter)."""

    def by_kernel(m):
        result = jax.ShapeDtypeStruct((size,), jnp.int32)
        return _call(_target("nonzero"), result, m, np.array([fill], np.int32))

    def by_jax(m):
        return jnp.nonzero(m, size=size, fill_value=fill)[0].astype(jnp.int32)

    return on_cpu(by_kernel, by_jax, mask)
