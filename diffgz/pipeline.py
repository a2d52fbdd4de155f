"""The pipeline: scene -> transform -> rasterize -> interpolate -> shade -> compose -> display.

``rasterize`` turns a scene's geometry and camera into fragments; ``shade`` turns
fragments and the scene's normals, lights and material into the float image; ``render``
is their composition. With fixed geometry, rasterize once and re-shade.
"""

from __future__ import annotations

import functools
import numbers

import jax
import jax.numpy as jnp

from . import camera as cam
from .compose import compose
from .images import background_color, ctoi
from .errors import DiffgzError
from .interpolate import interpolate, interpolate_channels, per_triangle
from .raster import (
    DEFAULT_TILE,
    LISTED_ROWS,
    Fragments,
    count_rows,
    padded_size,
    list_rows,
    rasterize_hard,
    rasterize_soft,
)
from .defaults import DEFAULT_GAMMA, DEFAULT_K, DEFAULT_SIGMA, LISTINGS, MODES
from .scene import Scene
from .safe import materialized
from .lighting import LIGHT_TERMS, renormalize, shade_vertices
from .transform import compose_stacks, normals_to_image, to_screen
from .memory import keep_freed_memory

# Each call's scratch memory from the heap, not mapped afresh (diffgz.memory).
keep_freed_memory()


def stacks(scene: Scene):
    """Xsm (4, 4) and Xnorm (3, 3): the tops of the two matrix stacks."""
    c = scene.camera
    return compose_stacks(
        cam.Xsp(scene.width, scene.height, scene.dtype),
        cam.Xpi(c.fov),
        cam.Xiw(c.position, c.lookat, c.worldup),
        scene.matrices,
    )


def screen_space(scene: Scene):
    """Screen-space vertices (T, 3, 3) and the in-front mask (T,)."""
    Xsm, _ = stacks(scene)
    return to_screen(scene.mesh.positions, Xsm)


def image_normals(scene: Scene):
    """Unit image-space vertex normals (T, 3, 3)."""
    _, Xnorm = stacks(scene)
    return normals_to_image(scene.mesh.normals, Xnorm)


def _is_traced(tree) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))


def _check_choice(name: str, value, choices):
    if value not in choices:
        raise DiffgzError(f"unknown {name} {value!r}: expected one of {', '.join(choices)}")


def _raster_args(scene: Scene, mode: str, sigma, gamma, K):
    """Checked (sigma, gamma, K) for ``mode``: None, None, 1 in hard mode; sigma and gamma
    as arrays of the scene's dtype in soft mode (traced, so that a sweep compiles once)."""
    _check_choice("mode", mode, MODES)
    for name in ("width", "height"):
        value = getattr(scene, name)
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
            raise DiffgzError(f"scene {name} must be a positive integer, got {value!r}")
    if mode == "hard":
        return None, None, 1
    if isinstance(K, bool) or not isinstance(K, int) or K < 1:
        raise DiffgzError(f"K (candidates per pixel) must be a positive integer, got {K!r}")
    for name, value in (("sigma", sigma), ("gamma", gamma)):
        if not _is_traced(value) and not float(value) > 0:
            raise DiffgzError(f"{name} must be positive, got {value!r}")
    return jnp.asarray(sigma, scene.dtype), jnp.asarray(gamma, scene.dtype), K


def _check_tile(tile, chunk):
    for name, value in (("tile", tile), ("chunk", chunk)):
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, int) or value < 1
        ):
            raise DiffgzError(f"{name} must be a positive integer, got {value!r}")


def _unfolded(tree):
    """``tree``'s numbers behind an optimisation barrier: where a caller's jit closes over a
    scene (or sigma), XLA would fold what depends on it at compile time, in another
    rounding, and the image would no longer be the eager one bit for bit."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return jax.tree_util.tree_unflatten(treedef, jax.lax.optimization_barrier(leaves))


def _fragments(scene: Scene, mode, sigma, gamma, K, tile, chunk) -> Fragments:
    scene, sigma, gamma = _unfolded((scene, sigma, gamma))
    screen, in_front = screen_space(scene)
    size = dict(width=scene.width, height=scene.height, tile=tile, chunk=chunk)
    if mode == "hard":
        return rasterize_hard(screen, in_front, **size)
    return rasterize_soft(screen, in_front, sigma=sigma, gamma=gamma, K=K, **size)


# jax.jit rather than eqx.filter_jit: a scene is a pytree whose static fields are hashable,
# and jax.jit's dispatch costs microseconds where filter_jit's costs about a millisecond.
_STATIC = ("mode", "K", "tile", "chunk")
_rasterize = jax.jit(_fragments, static_argnames=_STATIC)


def rasterize(
    scene: Scene,
    mode: str = "hard",
    *,
    sigma=DEFAULT_SIGMA,
    gamma=DEFAULT_GAMMA,
    K: int = DEFAULT_K,
    tile: int = DEFAULT_TILE,
    chunk: int | None = None,
) -> Fragments:
    """Dense fragments (H, W, K) of the scene's triangles (see ``raster.Fragments``), the
    same under jit and outside it, for any scene: no size to give, nothing to overflow.

    mode: "hard" (the course's rasterizer, K = 1) or "soft" (``raster.coverage``: coverage
    a smoothstep of d / sigma over [-sigma, sigma], sigma in pixels; soft depth order with
    temperature gamma, a fraction of the scene's depth range; K candidates per pixel).
    sigma and gamma may be traced. tile: tile size in pixels for binning; chunk: (triangle,
    tile) pairs per loop step (default ``raster.chunk_size``). Both only change the speed.
    To re-shade a fixed raster at the cost of what is on screen, ``compact`` it.
    """
    sigma, gamma, K = _raster_args(scene, mode, sigma, gamma, K)
    _check_tile(tile, chunk)
    return _rasterize(scene, mode=mode, sigma=sigma, gamma=gamma, K=K, tile=tile, chunk=chunk)


# Dense fragments are shaded as listed rows (``raster.list_rows``) at the first of these
# sizes (fractions of H x W) that holds the rows drawn, and as they are where none does.
# Every size is a branch of a lax.switch, compiled forward and backward: these two compile
# the teapot's gradient at 256 px 10 to 28% faster than three sizes (3/8, 3/4, 3/2) did,
# with the same images and run times within the noise.
LISTED_SIZES = (1 / 2, 3 / 2)
# Images of fewer pixels are shaded dense: there, listing saves little of the run and its
# branches (compiled each, and again in the gradient) double to triple the compile time
# (python -m bench.shading_listing measures both).
LISTED_FROM = 128 * 256


def shade(fragments: Fragments, scene: Scene, *, listing: str = "auto") -> jax.Array:
    """The float image (H, W, 3) in [0, 1] from fragments and the scene's shading inputs.

    flat ("flat"): one colour per triangle, the lighting equation at its first vertex's
    normal (HW4 slides); with no directional light, the GZ_RGB_COLOR colour in
    ``mesh.colors`` where there is one (HW3 behaviour). Gouraud ("color"): shade the
    vertices, interpolate the colours. Phong ("normals"): interpolate the normals,
    re-normalise, shade every fragment. Soft fragments smooth the lighting's sign rule over
    their ``sign_width`` (coverage.SIGN_WIDTH gamma), so that the soft image is continuous in
    the normals.

    Shading costs what is on screen: dense Gouraud and Phong fragments are shaded as the
    rows of the pixels drawn (soft: the slots occupied), listed at one of a few static
    sizes (``LISTED_SIZES``) chosen at run time by ``lax.switch``, from ``LISTED_FROM``
    pixels up; the image is the same to rounding (float32: 1e-7). Differentiated, the
    branches for soft fragments are rematerialised (``jax.checkpoint``), keeping only their
    listed rows and per-light terms (``raster.fragments.LISTED_ROWS``,
    ``lighting.LIGHT_TERMS``): every value a branch keeps for the backward pass is an output
    of the switch, filled with zeros by the branches not taken.

    listing: "auto" (above) or "always": listed whatever the image's size. Below
    LISTED_FROM pixels that compiles about twice as long, and pays where a program runs many
    times over a raster that leaves most slots empty, as a pose fit's does (``fitting``
    passes it; the README has the figures).
    """
    _check_choice("listing", listing, LISTINGS)
    return _shade_jit(fragments, scene, listing=listing)


@functools.partial(jax.jit, static_argnames=("listing",))
def _shade_jit(fragments: Fragments, scene: Scene, listing: str) -> jax.Array:
    if fragments.listed or scene.interp == "flat":
        return _shade(fragments, scene)
    H, W, K = fragments.tri.shape
    if listing == "auto" and H * W < LISTED_FROM:
        return _shade(fragments, scene)
    sizes = [padded_size(f * H * W) for f in LISTED_SIZES if f * H * W < H * W * K]
    branches = [functools.partial(_shade_rows, size=r) for r in sizes] + [_shade]
    if fragments.sign_width is not None:
        # Soft: rematerialised. Kept whole, the residuals (about 350) were written as zeros
        # by every branch but the one taken: 40% of a 256 x 256 geometry gradient. The rows
        # and light terms are kept, so that a material gradient recomputes nothing. Hard ones
        # (K = 1) keep fewer; rematerialised, their gradients took 6 to 30% longer.
        policy = jax.checkpoint_policies.save_only_these_names(LIGHT_TERMS, LISTED_ROWS)
        branches = [jax.checkpoint(b, policy=policy) for b in branches]
    level = sum((count_rows(fragments) > r).astype(jnp.int32) for r in sizes)
    # The vertex normals once, before the switch, rather than in each branch (each compiled
    # its own (T x 3, 3) product): the same bits. Paired, on the 10k sphere at 256 x 256 the
    # hard render took 0.84 to 0.98 of its time (2026-12-21); at 1k, no change.
    N = image_normals(_unfolded(scene))
    return jax.lax.switch(level, branches, fragments, scene, N)


def _shade_rows(fragments: Fragments, scene: Scene, N, size: int) -> jax.Array:
    return _shade(list_rows(fragments, size), scene, N)


def _shade(fragments: Fragments, scene: Scene, N=None) -> jax.Array:
    background = background_color(scene.background, scene.dtype)
    if scene.mesh.positions.shape[0] == 0:  # no triangle: the background everywhere
        return jnp.broadcast_to(background, (scene.height, scene.width, 3))
    scene = _unfolded(scene)
    if N is None:
        N = image_normals(scene)
    light = (scene.material, scene.lights, scene.ambient, fragments.sign_width)
    if scene.interp == "flat":
        if scene.lights.direction.shape[0] == 0 and scene.mesh.colors is not None:
            colors = scene.mesh.colors
        else:
            colors = shade_vertices(N[:, 0, :], *light)
        fragment_colors = per_triangle(colors, fragments)
    elif scene.interp == "color":
        fragment_colors = interpolate(shade_vertices(N, *light), fragments)
    else:
        # Materialised: XLA would redo the gather and normalisation in every light and channel.
        # Soft fragments' predicate tests an input (``materialized``'s key), which spares the
        # smooth normalisation's branch an array of its own; hard ones keep the first normal,
        # with which the course's images were frozen bit for bit (the other fuses N / |N|
        # differently, and moves the last bit of some pixels).
        N_pixel = renormalize(interpolate_channels(N, fragments), fragments.sign_width)
        key = None if fragments.sign_width is None else fragments.bary
        N_pixel = materialized(jnp.stack(N_pixel, axis=-1), key=key)
        fragment_colors = shade_vertices(N_pixel, *light)
    return compose(fragment_colors, fragments, background)


def render(
    scene: Scene,
    mode: str = "hard",
    *,
    sigma=DEFAULT_SIGMA,
    gamma=DEFAULT_GAMMA,
    K: int = DEFAULT_K,
    tile: int = DEFAULT_TILE,
    chunk: int | None = None,
    listing: str = "auto",
) -> jax.Array:
    """The float image (H, W, 3) of a scene: ``shade(rasterize(scene, ...), scene)``, as one
    compiled program.

    In hard mode, ``display(render(scene))`` is the course's 12-bit display exactly. See
    ``rasterize`` for the soft mode's sigma, gamma and K, and ``shade`` for listing.
    """
    sigma, gamma, K = _raster_args(scene, mode, sigma, gamma, K)
    _check_tile(tile, chunk)
    _check_choice("listing", listing, LISTINGS)
    return _render(
        scene, mode=mode, sigma=sigma, gamma=gamma, K=K, tile=tile, chunk=chunk, listing=listing
    )


@functools.partial(jax.jit, static_argnames=(*_STATIC, "listing"))
def _render(scene: Scene, mode, sigma, gamma, K, tile, chunk, listing):
    fragments = _fragments(scene, mode, sigma, gamma, K, tile, chunk)
    return _shade_jit(fragments, scene, listing=listing)  # listing checked by render


@jax.jit
def display(image) -> jax.Array:
    """The 12-bit display (H, W, 3) int32 of a float image (ctoi: clamp, truncate), as one
    compiled program (eagerly, its four operations would each compile one)."""
    return ctoi(image)
