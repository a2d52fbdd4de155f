"""The compiled CPU kernels ((diffgz.raster.kernel)) against the pure-JAX path they stand in for: the
same z-buffer winners and the same soft candidates, pixel for pixel, on the course's scenes,
on random triangles (shared edges, exact ties, off-screen and degenerate ones), at several
tile sizes, in float32 and float64, with packed and exact soft keys."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffgz
from diffgz import raster
from diffgz.pipeline import screen_space
from diffgz.presets import application4_scene, default_scene, torus
from diffgz.raster import kernel
from diffgz.raster.topk import packed_levels
from diffgz.scene import Mesh

pytestmark = pytest.mark.skipif(
    not kernel.available, reason="Numba not installed (or DIFFGZ_KERNEL=jax)"
)


_PAIRS = {}


def both_paths(fn, *args, static=()):
    """fn(*args) through the kernel and through the pure-JAX path. The choice is made when
    tracing, so each path has its own jit, only ever traced in its own mode (fn calls
    diffgz.raster, which jits nothing itself); scenes of one shape share the compilations.
    The pure path's jit is of a new ``functools.partial`` of fn: JAX caches a trace by the
    function traced, so that two jits of fn itself would share the kernel's trace (and the
    pure path would never run; ``test_both_paths_trace_apart``)."""
    if (fn, static) not in _PAIRS:
        _PAIRS[fn, static] = (
            jax.jit(fn, static_argnums=static),
            jax.jit(functools.partial(fn), static_argnums=static),
        )
    with_kernel, pure = _PAIRS[fn, static]
    got = with_kernel(*args)
    kernel.available = False
    try:
        want = pure(*args)
    finally:
        kernel.available = True
    return got, want


def test_both_paths_trace_apart():
    """The pure-JAX side of ``both_paths`` holds no kernel call, and the kernel side does."""
    screen, in_front = random_screen(0, 8, 9, 7)
    both_paths(hard_winners, screen, in_front, 9, 7, static=(2, 3))
    with_kernel, pure = _PAIRS[hard_winners, (2, 3)]
    kernel.available = False
    try:
        pure_text = pure.lower(screen, in_front, 9, 7).as_text()
    finally:
        kernel.available = True
    assert kernel.PREFIX + "zbuffer" in with_kernel.lower(screen, in_front, 9, 7).as_text()
    assert kernel.PREFIX not in pure_text


def hard_winners(screen, in_front, width, height, tile=4):
    return raster.rasterize_hard(screen, in_front, width, height, tile=tile).tri


def soft_chosen(screen, in_front, width, height, sigma, K):
    selection = raster.select_soft(screen, in_front, width, height, sigma=sigma, K=K)
    return selection.chosen, selection.truncated, selection.runner_up, selection.valid_tri


def random_screen(seed, T, W, H, dtype=np.float32):
    """Triangles on an integer grid (many pixel centres exactly on edges), a fan of shared
    edges, copies of one triangle at equal depth, and some off-screen or zero-area ones."""
    rng = np.random.default_rng(seed)
    xy = rng.integers(-3, max(W, H) + 3, size=(T, 3, 2)).astype(dtype)
    xy[: T // 4] += rng.uniform(-0.5, 0.5, size=(T // 4, 3, 2)).astype(dtype)  # some off-grid
    z = rng.uniform(0.1, 0.9, size=(T, 3, 1)).astype(dtype)
    screen = np.concatenate([xy, z], axis=-1)
    screen[T // 2 : T // 2 + 3] = screen[T // 2]  # three identical triangles: the earliest wins
    screen[-2, :, :2] = [[1, 1], [5, 5], [9, 9]]  # collinear: zero area
    centre = np.array([W / 2, H / 2, 0.5], dtype)
    for k in range(6):  # a fan around the image centre: every spoke a shared edge
        a, b = 2 * np.pi * k / 6, 2 * np.pi * (k + 1) / 6
        screen[k] = [
            centre,
            centre + [6 * np.cos(a), 6 * np.sin(a), 0.1],
            centre + [6 * np.cos(b), 6 * np.sin(b), 0.1],
        ]
    return jnp.asarray(screen), jnp.ones(T, bool)


@pytest.mark.parametrize("tile", [1, 3, 4])
@pytest.mark.parametrize("seed", [0, 1])
def test_zbuffer_matches_pure_jax_on_random_triangles(seed, tile):
    screen, in_front = random_screen(seed, 60, 23, 17)
    got, want = both_paths(hard_winners, screen, in_front, 23, 17, tile, static=(2, 3, 4))
    np.testing.assert_array_equal(got, want)
    assert 0 < int(jnp.sum(want < 60)) < 23 * 17  # some pixels drawn, some not


def test_zbuffer_matches_pure_jax_on_extreme_triangles():
    """The kernel bins triangles itself: non-finite, huge, behind-the-eye, off-screen and
    sliver triangles are kept or dropped exactly as ``raster.bin_triangles`` does."""
    screen, in_front = random_screen(3, 40, 23, 17)
    screen, in_front = np.array(screen), np.array(in_front)
    screen[0, 1, 0] = np.nan
    screen[1, 2, 1] = np.inf
    screen[2, 0, 2] = -np.inf
    screen[3, :, :2] = [[-1e6, -1e6], [1e6, 0], [0, 1e6]]  # huge, covers the image
    screen[4, :, :2] = [[-5, -5], [-1, -4], [-3, -1]]  # off-screen
    screen[5, :, :2] = [[2.5, 2.5], [3.5, 2.5], [3.0, 2.9]]  # no pixel centre in its box
    screen[6, :, :2] = [[0.5, 0.9], [22.5, 0.9], [0.5, 1.1]]  # a sliver over half a row
    screen[7, :, :2] = [[-1e30, 3], [1e30, 3.5], [0, 1e30]]  # its edge functions overflow
    in_front[8] = False
    screen[3:8, :, 2] = 0.05  # in front of the others, the sliver nearer still
    screen[6, :, 2] = 0.01
    got, want = both_paths(
        hard_winners, jnp.asarray(screen), jnp.asarray(in_front), 23, 17, static=(2, 3)
    )
    np.testing.assert_array_equal(got, want)
    drawn = set(np.unique(np.asarray(want)).tolist())
    assert {3, 6} <= drawn  # the huge triangle and the sliver
    assert not drawn & {0, 1, 2, 4, 5, 8}


def test_zbuffer_of_a_one_pixel_image():
    """A 1 x 1 image: the kernel's z-buffer starts at 1 (its offsets held only 0, and it
    read the 1 past their end, so that the pixel was left undrawn)."""
    screen = jnp.array([[[-5, -5, 0.5], [5, -5, 0.5], [0, 5, 0.5]]], jnp.float32)
    got, want = both_paths(hard_winners, screen, jnp.ones(1, bool), 1, 1, static=(2, 3))
    np.testing.assert_array_equal(got, want)
    assert np.asarray(want).ravel().tolist() == [0]


def test_zbuffer_matches_pure_jax_in_float64():
    with jax.enable_x64(True):
        screen, in_front = random_screen(2, 40, 19, 21, np.float64)
        assert screen.dtype == jnp.float64
        got, want = both_paths(hard_winners, screen, in_front, 19, 21, static=(2, 3))
        np.testing.assert_array_equal(got, want)


@pytest.mark.slow
def test_course_scenes_same_winners_and_candidates(course):
    """The six reference scenes: the same hard winners and the same soft candidates (K = 4,
    packed keys), hence the same images."""
    for path in sorted(course.scenes.glob("*.json")):
        scene = diffgz.load_scene(path)
        screen, in_front = screen_space(scene)
        size = (scene.width, scene.height)
        got, want = both_paths(hard_winners, screen, in_front, *size, static=(2, 3))
        np.testing.assert_array_equal(got, want, err_msg=path.name)
        got, want = both_paths(soft_chosen, screen, in_front, *size, 0.5, 4, static=(2, 3, 5))
        assert int(got[1]) == int(want[1])
        assert int(want[1]) > 0 or path.name.startswith("tri.")  # the teapot has more than 4
        slots = [np.concatenate([c[0], c[2][..., None]], axis=-1) for c in (got, want)]
        differ = np.argwhere(np.any(slots[0] != slots[1], axis=-1))
        # Packed float32 keys are quantised, and the two paths round them in their own
        # orders of operations: candidates whose keys lie within a quantum may come out in
        # either order (coverage.py). Two pixels of pot4.p and pot4.g do so (0.2 and 0.55
        # quanta apart, 2026-12-21); each path's order must be right to within a quantum.
        assert len(differ) <= 4, (path.name, len(differ))
        for y, x in differ:
            for order in (slots[0][y, x], slots[1][y, x]):
                keys = _keys_in_float64(screen, want[3], order, x, y, sigma=0.5)
                assert np.all(np.diff(keys) <= _quantum(screen.shape[0])), (path.name, y, x)


def _quantum(T):
    """The step of select_top's packed float32 keys for T triangles (soft.select_soft)."""
    lo, hi = raster.coverage.KEY_RANGE
    return (hi - lo) / packed_levels(T)


def _keys_in_float64(screen, valid_tri, order, x, y, sigma):
    """The selection keys (``coverage.selection_key``) of triangles ``order`` at pixel
    (x, y), worked out in float64 over the depth range of the triangles drawn
    (``SoftSelection.valid_tri``, as soft.select_soft takes it); 0 for an empty slot (T)."""
    with jax.enable_x64(True):
        s = jnp.asarray(screen, jnp.float64)
        near, far = raster.coverage.depth_range(s, jnp.asarray(valid_tri))
        keys = []
        for t in order.tolist():
            if t >= s.shape[0]:
                keys.append(0.0)
                continue
            tri = raster.coverage.triangles(*(list(s[t, :, i]) for i in range(3)))
            d, _, z, _ = raster.coverage.soft_terms(tri, jnp.float64(x), jnp.float64(y))
            z_prime = raster.coverage.inverse_depth(z, near, far)
            keys.append(float(raster.coverage.selection_key(d, z_prime, jnp.float64(sigma))))
    return np.array(keys)


@pytest.mark.parametrize("K", [1, 3, 12])
def test_soft_candidates_match_pure_jax(K):
    """The K kept and the runner-up; K = 12 runs the pure-JAX rounds in their loop."""
    scene = default_scene(40, 40)
    screen, in_front = screen_space(scene)
    got, want = both_paths(soft_chosen, screen, in_front, 40, 40, 0.7, K, static=(2, 3, 5))
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[2], want[2])
    assert int(got[1]) == int(want[1]) == int(jnp.sum(want[2] < screen.shape[0]))
    assert int(want[1]) > 0 or K == 12


def test_soft_candidates_with_exact_keys_match_pure_jax():
    """Past 2^15 triangles the keys are not packed (select_top compares exact floats)."""
    positions, normals = torus(n_major=120, n_minor=140)  # 33,600 triangles
    scene = application4_scene(Mesh(jnp.asarray(positions), jnp.asarray(normals)), 48, 48)
    assert packed_levels(scene.mesh.positions.shape[0]) == 0
    screen, in_front = screen_space(scene)
    got, want = both_paths(soft_chosen, screen, in_front, 48, 48, 0.5, 2, static=(2, 3, 5))
    np.testing.assert_array_equal(got[0], want[0])
    assert int(got[1]) == int(want[1]) > 0
