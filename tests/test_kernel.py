"""The compiled CPU kernels ((diffgz.raster.kernel)) against the pure-JAX path they stand in for: the
same z-buffer winners and the same soft candidates, pixel for pixel, on the course's scenes,
on random triangles (shared edges, exact ties, off-screen and degenerate ones), at several
tile sizes, in float32 and float64, with packed and exact soft keys."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffgz
from diffgz import raster
from diffgz.raster import kernel
from diffgz.presets import application4_scene, default_scene, torus
from diffgz.pipeline import screen_space
from diffgz.scene import Mesh

pytestmark = pytest.mark.skipif(
    not kernel.available, reason="Numba not installed (or DIFFGZ_KERNEL=jax)"
)


_PAIRS = {}


def both_paths(fn, *args, static=()):
    """fn(*args) through the kernel and through the pure-JAX path. The choice is made when
    tracing, so each path has its own jit of fn, only ever traced in its own mode (fn calls
    diffgz.raster, which jits nothing itself); scenes of one shape share the compilations."""
    if fn not in _PAIRS:
        _PAIRS[fn] = (jax.jit(fn, static_argnums=static), jax.jit(fn, static_argnums=static))
    with_kernel, pure = _PAIRS[fn]
    got = with_kernel(*args)
    kernel.available = False
    try:
        want = pure(*args)
    finally:
        kernel.available = True
    return got, want


def hard_winners(screen, in_front, width, height, tile=4):
    return raster.rasterize_hard(screen, in_front, width, height, tile=tile).tri


def soft_chosen(screen, in_front, width, height, sigma, K):
    selection = raster.select_soft(screen, in_front, width, height, sigma=sigma, K=K)
    return selection.chosen, selection.truncated, selection.runner_up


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
        np.testing.assert_array_equal(got[0], want[0], err_msg=path.name)
        assert int(got[1]) == int(want[1])
        assert int(want[1]) > 0 or path.name.startswith("tri.")  # the teapot has more than 4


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
    assert 31 - scene.mesh.positions.shape[0].bit_length() < 16
    screen, in_front = screen_space(scene)
    got, want = both_paths(soft_chosen, screen, in_front, 48, 48, 0.5, 2, static=(2, 3, 5))
    np.testing.assert_array_equal(got[0], want[0])
    assert int(got[1]) == int(want[1]) > 0
