"""The pipeline: scene -> transform -> rasterize -> interpolate -> shade -> compose -> display.

``rasterize`` turns a scene's geometry and camera into fragments; ``shade`` turns
fragments and the scene's normals, lights and material into the float image; ``render``
is their composition. With fixed geometry, rasterize once and re-shade.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from . import camera as cam
from .compose import compose
from .display import background_color, ctoi
from .errors import DiffgzError
from .interpolate import interpolate, interpolate_channels, per_triangle
from .raster import (
    DEFAULT_TILE,
    Fragments,
    compact,
    count_pairs,
    default_capacity,
    rasterize_hard,
    rasterize_soft,
    select_soft,
    soft_fragments,
    to_slots,
)
from .soft import CUTOFF
from .scene import Scene
from .safe import materialized
from .shade import renormalize, shade_vertices
from .transform import compose_stacks, normals_to_image, to_screen

MODES = ("hard", "soft")
DEFAULT_SIGMA = 0.5  # pixels
DEFAULT_GAMMA = 0.01  # of the scene's depth range
DEFAULT_K = 4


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


@eqx.filter_jit
def _pair_count(scene: Scene, tile: int, grow):
    screen, in_front = screen_space(scene)
    return count_pairs(screen, in_front, scene.width, scene.height, tile, grow)


def _is_traced(tree) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))


def resolve_capacity(
    scene: Scene, tile: int = DEFAULT_TILE, capacity: int | None = None, grow=0.0
) -> int:
    """The (triangle, tile) pair capacity to compile for.

    Given: used as is. With concrete inputs: the pairs are counted first (a cheap pass) and
    rounded up (``raster.default_capacity``). Under a caller's jit (traced inputs): a bound from the
    static sizes, 4 pairs a triangle (more for grown boxes) plus 2 a tile; rasterize raises
    if it overflows. grow: pixels by which soft mode grows the boxes (sigma * CUTOFF).
    """
    if capacity is not None:
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise DiffgzError(f"capacity must be a positive integer, got {capacity!r}")
        return capacity
    if _is_traced((scene, grow)):
        if _is_traced(grow):
            raise DiffgzError("under jit with a traced sigma, pass capacity= (the pair list size)")
        n_tiles = -(-scene.width // tile) * -(-scene.height // tile)
        per_triangle = 4 * (1 + 2 * float(grow) / tile) ** 2
        return default_capacity(int(per_triangle * scene.mesh.positions.shape[0]) + 2 * n_tiles)
    return default_capacity(int(_pair_count(scene, tile, grow)))


def _check_overflow(fragments: Fragments, capacity: int) -> Fragments:
    return eqx.error_if(
        fragments,
        fragments.overflow > 0,
        f"diffgz: more (triangle, tile) pairs than the capacity of {capacity}; "
        "pass a larger capacity= (or none, outside jit, to have it counted)",
    )


@eqx.filter_jit
def _rasterize(scene: Scene, mode, tile, capacity, check, sigma, gamma, K) -> Fragments:
    screen, in_front = screen_space(scene)
    size = dict(width=scene.width, height=scene.height, capacity=capacity, tile=tile)
    if mode == "hard":
        fragments = rasterize_hard(screen, in_front, **size)
    else:
        fragments = rasterize_soft(screen, in_front, sigma=sigma, gamma=gamma, K=K, **size)
    return _check_overflow(fragments, capacity) if check else fragments


@eqx.filter_jit
def _select_soft(scene: Scene, tile, capacity, sigma, K):
    screen, in_front = screen_space(scene)
    selection = select_soft(screen, in_front, scene.width, scene.height, sigma=sigma, K=K,
                            capacity=capacity, tile=tile)  # fmt: skip
    occupied = selection.chosen < screen.shape[0]
    return selection, jnp.sum(jnp.any(occupied, axis=-1)), jnp.sum(occupied)


@eqx.filter_jit
def _soft_rows(scene: Scene, selection, rows: int, capacity, check, sigma, gamma, slots=None):
    """Soft fragments for the pixels with candidates, and how many of their slots weigh more
    than 0; with ``slots``, the fragments as one row per slot (``to_slots``)."""
    screen, _ = screen_space(scene)
    used = (selection.chosen[..., 0] < screen.shape[0]).reshape(-1)  # the best slot first
    (pixels,) = jnp.nonzero(used, size=rows, fill_value=used.size)
    fragments = soft_fragments(screen, selection, sigma, gamma, rows=pixels)
    n_slots = jnp.sum(fragments.weight > 0)
    if slots is not None:
        fragments = to_slots(fragments, slots)
    return (_check_overflow(fragments, capacity) if check else fragments), n_slots


_to_slots = eqx.filter_jit(to_slots)


@eqx.filter_jit
def _shade_slots(fragments: Fragments, slots: int, scene: Scene) -> jax.Array:
    return shade(to_slots(fragments, slots), scene)


def rasterize(
    scene: Scene,
    mode: str = "hard",
    *,
    sigma=DEFAULT_SIGMA,
    gamma=DEFAULT_GAMMA,
    K: int = DEFAULT_K,
    tile: int = DEFAULT_TILE,
    capacity: int | None = None,
    check: bool = True,
    compact_pixels: bool | None = None,
) -> Fragments:
    """Fragments of the scene's triangles (see ``raster.Fragments``).

    mode: "hard" (the course's rasterizer, K = 1) or "soft" (``soft`` module: coverage
    a smoothstep of d / sigma over [-sigma, sigma], sigma in pixels; soft depth order with
    temperature gamma, a fraction of the scene's depth range; K candidates per pixel).
    sigma and gamma may be traced. tile: tile size in pixels for binning. capacity: static
    size of the (triangle, tile) pair list (see ``resolve_capacity``). check: raise when
    pairs overflowed the capacity; with False, ``Fragments.overflow`` counts them and the
    image is incomplete. compact_pixels: list fragments only for the pixels that have any
    (``raster.compact``; soft mode: one row per occupied slot, ``raster.to_slots``), so that
    shading costs what is on screen; default: when called outside jit (the pixels are
    counted first), dense (H, W, K) fragments under jit.
    """
    fragments, slots = _rasterize_parts(scene, mode, sigma=sigma, gamma=gamma, K=K, tile=tile, capacity=capacity,
                                        check=check, compact_pixels=compact_pixels)  # fmt: skip
    return fragments if slots is None else _to_slots(fragments, slots)


def _rasterize_parts(scene: Scene, mode: str, *, sigma, gamma, K: int, tile: int, capacity, check: bool,
                      compact_pixels):  # fmt: skip
    """``rasterize``'s work: (fragments, slots). slots: None, or (eager soft mode) the static
    number of slots that ``to_slots`` lists the returned per-pixel fragments in."""
    if mode not in MODES:
        raise DiffgzError(f"unknown mode {mode!r}: expected one of {', '.join(MODES)}")
    if mode == "hard":
        sigma = gamma = None
        K, grow = 1, 0.0
    else:
        if isinstance(K, bool) or not isinstance(K, int) or K < 1:
            raise DiffgzError(f"K (candidates per pixel) must be a positive integer, got {K!r}")
        for name, value in (("sigma", sigma), ("gamma", gamma)):
            if not _is_traced(value) and not float(value) > 0:
                raise DiffgzError(f"{name} must be positive, got {value!r}")
        grow = sigma * CUTOFF if _is_traced(sigma) else float(sigma) * CUTOFF
        sigma = jnp.asarray(sigma, scene.dtype)  # traced, so a sweep compiles once
        gamma = jnp.asarray(gamma, scene.dtype)
    capacity = resolve_capacity(scene, tile, capacity, grow)
    eager = not _is_traced((scene, sigma, gamma))
    if compact_pixels is None:
        compact_pixels = eager
    if compact_pixels and not eager:
        raise DiffgzError("compact_pixels=True needs concrete inputs (the pixels are counted)")
    if compact_pixels and mode == "soft":
        selection, n_used, _ = _select_soft(scene, tile, capacity, sigma, K)
        rows = default_capacity(int(n_used))
        fragments, n_slots = _soft_rows(scene, selection, rows, capacity, check, sigma, gamma)
        # Slots of weight exactly 0 (fully hidden candidates) are left out.
        return fragments, default_capacity(int(n_slots))
    fragments = _rasterize(scene, mode, tile, capacity, check, sigma, gamma, K)
    return (compact(fragments) if compact_pixels else fragments), None


@eqx.filter_jit
def shade(fragments: Fragments, scene: Scene) -> jax.Array:
    """The float image (H, W, 3) in [0, 1] from fragments and the scene's shading inputs.

    flat ("flat"): one colour per triangle, the lighting equation at its first vertex's
    normal (HW4 slides); with no directional light, the GZ_RGB_COLOR colour in
    ``mesh.colors`` where there is one (HW3 behaviour). Gouraud ("color"): shade the
    vertices, interpolate the colours. Phong ("normals"): interpolate the normals,
    re-normalise, shade every fragment.
    """
    N = image_normals(scene)
    light = (scene.material, scene.lights, scene.ambient)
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
        N_pixel = materialized(jnp.stack(renormalize(interpolate_channels(N, fragments)), axis=-1))
        fragment_colors = shade_vertices(N_pixel, *light)
    return compose(fragment_colors, fragments, background_color(scene.background, scene.dtype))


def render(
    scene: Scene,
    mode: str = "hard",
    *,
    sigma=DEFAULT_SIGMA,
    gamma=DEFAULT_GAMMA,
    K: int = DEFAULT_K,
    tile: int = DEFAULT_TILE,
    capacity: int | None = None,
) -> jax.Array:
    """The float image (H, W, 3) of a scene: ``shade(rasterize(scene, ...), scene)``.

    In hard mode, ``display(render(scene))`` is the course's 12-bit display exactly. See
    ``rasterize`` for the soft mode's sigma, gamma and K.
    """
    fragments, slots = _rasterize_parts(scene, mode, sigma=sigma, gamma=gamma, K=K, tile=tile, capacity=capacity,
                                        check=True, compact_pixels=None)  # fmt: skip
    if slots is None:
        return shade(fragments, scene)
    return _shade_slots(fragments, slots, scene)  # shade(to_slots(...)) as one program


def display(image) -> jax.Array:
    """The 12-bit display (H, W, 3) int32 of a float image (ctoi: clamp, truncate)."""
    return ctoi(image)
