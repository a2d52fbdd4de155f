"""Soft-coverage rasterization: which K candidates each pixel keeps (``select_soft``: a CPU
kernel or the pure-JAX top-K, not differentiable), then their differentiable fragments
(``soft_fragments``) from the maths in ``coverage``."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Int

from . import coverage
from . import kernel
from ..safe import materialized, materialized_gradient
from .binning import DEFAULT_TILE, bin_triangles, chunk_pairs, chunk_size, pair_chunks, tile_pixels
from .fragments import Fragments, no_fragments
from .topk import select_top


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


def select_soft(
    screen,
    in_front,
    width: int,
    height: int,
    *,
    sigma,
    K: int,
    tile: int = DEFAULT_TILE,
    chunk: int | None = None,
) -> SoftSelection:
    """Soft-mode binning and candidate choice (``coverage`` module docstring).

    Triangles are binned with their bounding boxes grown by sigma * CUTOFF pixels, where
    coverage ends; for each (triangle, tile) pair every pixel's ``selection_key`` is
    computed and the K largest per pixel are kept, and the best after them (the runner-up).
    In float32, keys closer than 3 / 2^16 or less (depending on the number of triangles)
    count as equal (``select_top``); in float64 keys are compared exactly.
    """
    T = screen.shape[0]
    dtype = screen.dtype
    fixed = jax.lax.stop_gradient(screen)
    reach = jax.lax.stop_gradient(coverage.CUTOFF * sigma)
    s = bin_triangles(fixed, in_front, width, height, tile, grow=reach)
    chunk = chunk or chunk_size(T, width, height, tile)
    # The triangle set-up once per triangle; each chunk gathers its pairs' rows.
    setup = coverage.triangles(*(_vertices(fixed[..., c]) for c in range(3)))
    near, far = coverage.depth_range(fixed, s.valid)
    dx, dy = tile_pixels(tile)
    n_pix = width * height

    def fragments_of(i):
        pairs = chunk_pairs(s, i * chunk, chunk, tile)
        tri, ox_i, oy_i, live = pairs
        # Each pair's set-up gathered once: XLA would otherwise redo the gathers for every
        # pixel of the tile.
        pair = materialized(jax.tree_util.tree_map(lambda a: a[tri][:, None], setup))
        px, py = ox_i[:, None] + dx, oy_i[:, None] + dy
        d, _, z, ok = coverage.soft_terms(pair, px.astype(dtype), py.astype(dtype))
        key = coverage.selection_key(d, coverage.inverse_depth(z, near, far), sigma)
        keep = live[:, None] & ok & (d > -reach) & pairs.in_box(s, px, py) & (z >= 0) & (z < 1)
        pix = jnp.where(keep, py * width + px, n_pix)
        return pix.ravel(), key.ravel(), jnp.broadcast_to(tri[:, None], pix.shape).ravel()

    # Keys are quantised (``select_top``) in float32 only: in float64 the kept candidates
    # are exactly those of largest key, so that their fade (``soft_fragments``) is exact.
    key_range = coverage.KEY_RANGE if dtype == jnp.float32 else None

    def by_jax(*_):
        n_chunks = pair_chunks(s, chunk)
        return select_top(fragments_of, n_chunks, n_pix, T, K, key_range=key_range, spare=True)

    def by_kernel(s, setup, near, far, sigma, reach):
        best = kernel.soft_candidates(s, setup, near, far, sigma, reach, K, width, height)
        return best[:, :K], best[:, K]

    fixed_sigma = jax.lax.stop_gradient(sigma)
    chosen, runner_up = kernel.on_cpu(by_kernel, by_jax, s, setup, near, far, fixed_sigma, reach)
    truncated = jnp.sum(runner_up < T).astype(jnp.int32)
    shape = (height, width)
    return SoftSelection(chosen.reshape(*shape, K), runner_up.reshape(shape), s.valid, truncated)


def _vertices(a):
    """The columns a[:, 0], a[:, 1], a[:, 2] of a (T, 3) array."""
    return a[:, 0], a[:, 1], a[:, 2]


def soft_fragments(screen, selection: SoftSelection, sigma, gamma) -> Fragments:
    """Differentiable soft fragments (H, W, K) of the chosen triangles.

    Each kept candidate's coverage is faded by its key's margin over the runner-up's
    (``coverage.fade``), so that a candidate leaves or enters the K kept at weight 0. The work
    runs with the K candidates on the leading axis (contiguous arrays for XLA's CPU loops);
    the result has them last.
    """
    T = screen.shape[0]
    dtype = screen.dtype
    height, width, K = selection.chosen.shape
    tri = jnp.moveaxis(selection.chosen, -1, 0)  # (K, H, W)
    py, px = jnp.meshgrid(jnp.arange(height), jnp.arange(width), indexing="ij")
    px, py = px.astype(dtype), py.astype(dtype)
    reach = jax.lax.stop_gradient(coverage.CUTOFF * sigma)
    near, far = coverage.depth_range(screen, selection.valid_tri)

    def terms(tri):
        t = jnp.minimum(tri, T - 1)
        coordinates = (_vertices(screen[..., c]) for c in range(3))  # x, y, z by vertex
        setup = coverage.triangles(*([v[t] for v in by_vertex] for by_vertex in coordinates))
        # The gradient of every set-up field once into memory (``safe.materialized_gradient``).
        setup = materialized_gradient(setup)
        d, bary, z, ok = coverage.soft_terms(setup, px, py, materialize=True)
        valid = (tri < T) & selection.valid_tri[t] & ok & (d > -reach)
        return d, coverage.shading_barycentrics(bary, setup, sigma), z, valid

    # The runner-up as a (K+1)-th candidate: one set of terms (and of their gradient) in the
    # program, not two; a second set, under a conditional, was a quarter of a soft
    # gradient's fusions and of its compile time. Where no pixel has more than K candidates
    # the runner-up is T everywhere, and its key 0 (it then costs 1 / K more terms). Its
    # key is computed from the same materialised d and z' as the kept ones' keys.
    every = jnp.concatenate([tri, selection.runner_up[None]])
    d, bary, z, valid = terms(every)
    # Materialised: aggregate reads each candidate's terms in every pair it forms, and z'
    # must be computed once (``coverage.aggregate``).
    d, z, z_prime = materialized((d, z, coverage.inverse_depth(z, near, far)))

    def split(a):  # the K kept and the runner-up (jnp.split, not slicing: ``interpolate_channels``)
        kept, runner_up = jnp.split(a, [K])
        return kept, runner_up[0]

    (d, d_next), (z_prime, z_next), (valid, valid_next) = split(d), split(z_prime), split(valid)
    key_next = jnp.where(valid_next, coverage.selection_key(d_next, z_next, sigma), 0)
    z, bary = split(z)[0], tuple(split(b)[0] for b in bary)
    # The coverage and keys into memory: the fade amplifies the keys' rounding (by up to
    # 1.5 / FADE, or 1.5 / (DEPTH_FADE gamma) between full layers), which should not depend
    # on how XLA fuses the rest of the program.
    covered = jnp.where(valid, coverage.coverage(d, sigma), 0)
    covered, *keys = materialized((covered, coverage.key_of_coverage(covered, z_prime), key_next))
    faded = coverage.fade(*keys, covered, gamma)
    # The weights into memory too: fused into shading, their rounding (amplified by 1 / gamma)
    # would depend on what the caller does with the image.
    weight, background = materialized(coverage.aggregate(covered, z_prime, gamma, faded))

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
        sign_width=jnp.asarray(coverage.SIGN_WIDTH * gamma, dtype),
    )


def rasterize_soft(
    screen,
    in_front,
    width: int,
    height: int,
    *,
    sigma,
    gamma,
    K: int,
    tile: int = DEFAULT_TILE,
    chunk: int | None = None,
) -> Fragments:
    """Soft-coverage rasterization: K dense fragments per pixel (``select_soft``, then
    ``soft_fragments`` evaluates the chosen K differentiably)."""
    if screen.shape[0] == 0:
        return no_fragments(width, height, K, screen.dtype)
    size = dict(tile=tile, chunk=chunk)
    selection = select_soft(screen, in_front, width, height, sigma=sigma, K=K, **size)
    return soft_fragments(screen, selection, sigma, gamma)
