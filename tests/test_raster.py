"""The hard rasterizer against an independent all-pairs model, and its discontinuity rules."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffgz import raster
from diffgz.errors import DiffgzError


def brute_force(screen, width, height):
    """Sequential z-buffer over all pixels x triangles in float64, strict <, same tie rule.

    Inside: for the triangle oriented to positive area, every edge function > 0, or = 0 on
    a top or left edge (A > 0, or A = 0 and B > 0, for E = A x + B y + C).
    """
    screen = np.asarray(screen, np.float64)
    zbuf = np.ones((height, width))
    owner = np.full((height, width), len(screen))
    py, px = np.mgrid[0:height, 0:width].astype(np.float64)
    for t, (v0, v1, v2) in enumerate(screen):
        area2 = (v1[0] - v0[0]) * (v2[1] - v0[1]) - (v2[0] - v0[0]) * (v1[1] - v0[1])
        if area2 == 0:
            continue
        if area2 < 0:
            v1, v2 = v2, v1
        inside = np.ones_like(px, bool)
        bary = []
        for a, b in ((v1, v2), (v2, v0), (v0, v1)):
            A, B = a[1] - b[1], b[0] - a[0]
            E = A * (px - a[0]) + B * (py - a[1])
            top_left = A > 0 or (A == 0 and B > 0)
            inside &= (E >= 0) if top_left else (E > 0)
            bary.append(E / abs(area2))
        z = v0[2] + bary[1] * (v1[2] - v0[2]) + bary[2] * (v2[2] - v0[2])  # exact if flat
        write = inside & (z < zbuf)
        zbuf[write] = z[write]
        owner[write] = t
    return owner


_rasterize = jax.jit(
    raster.rasterize_hard, static_argnums=(2, 3), static_argnames=("chunk", "tile")
)


def run(screen, width, height, tile=4, chunk=None, in_front=None):
    screen = jnp.asarray(screen, jnp.float32)
    if in_front is None:
        in_front = jnp.ones(screen.shape[0], bool)
    return _rasterize(screen, in_front, width, height, chunk=chunk, tile=tile)


EXACT_W, EXACT_H = 37, 29  # not multiples of the tile


def exact_grid(seed):
    """60 triangles with vertices on a 1/8-pixel grid: edge functions are exact in float32,
    so many samples lie exactly on edges and the tie rule is exercised; depths are constant
    per triangle with repeats, so the earlier-wins rule is too."""
    rng = np.random.default_rng(seed)
    xy = rng.integers(-16, 8 * 40, size=(60, 3, 2)) / 8.0
    z = rng.choice([0.2, 0.4, 0.6], size=(60, 1, 1)) * np.ones((1, 3, 1))
    screen = np.concatenate([xy, z], axis=-1)
    screen[5] = screen[4]  # a coincident pair: the earlier must win
    return screen


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("tile", [4, 8])
def test_matches_all_pairs_model_on_exact_grid(seed, tile):
    screen = exact_grid(seed)
    frags = run(screen, EXACT_W, EXACT_H, tile=tile)
    np.testing.assert_array_equal(
        np.asarray(frags.tri[..., 0]), brute_force(screen, EXACT_W, EXACT_H)
    )


@pytest.mark.slow
@pytest.mark.parametrize("chunk", [None, 7])
def test_pure_jax_path_matches_all_pairs_model_on_exact_grid(chunk, pure_jax):
    """The same six grids on the pure-JAX path, in one test: its programs hold a host
    callback (the pair-count check), which keeps them out of the compilation cache, so a
    test a grid would compile the same program six times. Chunk 7: the pairs visited over
    many loop steps, a triangle's tiles split across them."""
    for seed in range(6):
        screen = exact_grid(seed)
        frags = run(screen, EXACT_W, EXACT_H, tile=4, chunk=chunk)
        owner = brute_force(screen, EXACT_W, EXACT_H)
        np.testing.assert_array_equal(np.asarray(frags.tri[..., 0]), owner, err_msg=f"seed {seed}")


@pytest.mark.parametrize("seed", range(3))
def test_matches_all_pairs_model_with_sloped_depths(seed):
    rng = np.random.default_rng(100 + seed)
    T, W, H = 80, 48, 40
    xy = rng.uniform(-5, 50, size=(T, 3, 2))
    z = rng.uniform(0.05, 0.95, size=(T, 3, 1))
    screen = np.concatenate([xy, z], axis=-1)
    owner = np.asarray(run(screen, W, H).tri[..., 0])
    ref = brute_force(screen, W, H)
    # float32 against float64: allow a handful of samples that sit within rounding of an
    # edge or of a depth tie, and no more.
    assert (owner != ref).sum() <= 3


def test_shared_edge_draws_each_sample_once():
    # A square split along its diagonal, corners on pixel centres: the diagonal and the
    # square's sides pass exactly through samples.
    a, b, c, d = (2, 2, 0.5), (12, 2, 0.5), (12, 12, 0.5), (2, 12, 0.5)
    for first, second in [((a, b, c), (a, c, d)), ((a, c, b), (d, c, a))]:  # both windings
        f1 = np.asarray(run([first], 16, 16).tri[..., 0]) == 0
        f2 = np.asarray(run([second], 16, 16).tri[..., 0]) == 0
        assert not np.any(f1 & f2)
        both = np.asarray(run([first, second], 16, 16).tri[..., 0]) < 2
        np.testing.assert_array_equal(both, f1 | f2)
        # Top-left: the top row (y = 2) and left column (x = 2) are in, the right and
        # bottom sides (x = 12, y = 12) are out.
        expected = np.zeros((16, 16), bool)
        expected[2:12, 2:12] = True
        np.testing.assert_array_equal(both, expected)


def test_degenerate_triangles_draw_nothing():
    screen = [
        [(1, 1, 0.5), (9, 9, 0.5), (5, 5, 0.5)],  # collinear
        [(3, 3, 0.5), (3, 3, 0.5), (3, 3, 0.5)],  # coincident vertices
        [(2, 2, 0.5), (8, 2, 0.5), (2, 2, 0.5)],  # two coincident
    ]
    frags = run(screen, 12, 12)
    assert np.all(np.asarray(frags.tri) == 3)
    assert np.all(np.asarray(frags.background) == 1)


def test_behind_eye_and_far_triangles_are_skipped():
    tri = [(1, 1, 0.5), (9, 1, 0.5), (1, 9, 0.5)]
    frags = run([tri], 12, 12, in_front=jnp.array([False]))
    assert np.all(np.asarray(frags.tri) == 1)
    far = [(1, 1, 1.0), (9, 1, 1.0), (1, 9, 1.0)]  # z = MAXINT never passes the strict <
    assert np.all(np.asarray(run([far], 12, 12).tri) == 1)


@pytest.mark.parametrize("path", ["kernel", "jax"])
def test_offscreen_and_huge_triangles(path, request):
    if path == "jax":
        request.getfixturevalue("pure_jax")
    screen = [
        [(-50, -50, 0.3), (-40, -50, 0.3), (-50, -40, 0.3)],  # entirely off screen
        [(-1e7, -1e7, 0.6), (1e7, -1e7, 0.6), (0, 1e7, 0.6)],  # covers everything
    ]
    frags = run(screen, 10, 10, chunk=3)
    assert np.all(np.asarray(frags.tri) == 1)


@pytest.mark.slow
def test_chunk_size_changes_nothing_and_is_checked(pure_jax):
    """The pair list is visited in loop steps of ``chunk`` pairs: any chunk gives the same
    fragments, under jit included (a traced trip count); chunk and tile are checked."""
    from diffgz.presets import default_scene
    from diffgz.pipeline import rasterize

    scene = default_scene(48, 40)
    ref = rasterize(scene)
    for chunk in (1, 5, 64, 1 << 14):
        f = jax.jit(lambda s, c=chunk: rasterize(s, chunk=c))(scene)
        np.testing.assert_array_equal(np.asarray(f.tri), np.asarray(ref.tri))
        np.testing.assert_array_equal(np.asarray(f.bary), np.asarray(ref.bary))
    soft = rasterize(scene, "soft")
    for chunk in (3, 1 << 14):
        f = rasterize(scene, "soft", chunk=chunk)
        np.testing.assert_array_equal(np.asarray(f.tri), np.asarray(soft.tri))
        assert int(f.truncated) == int(soft.truncated)
    for bad in (0, -3, 2.5, True):
        with pytest.raises(DiffgzError, match="positive integer"):
            rasterize(scene, chunk=bad)
        with pytest.raises(DiffgzError, match="positive integer"):
            rasterize(scene, tile=bad)


def test_barycentrics_interpolate_the_plane():
    screen = jnp.array([[(1.0, 1.0, 0.2), (9.0, 2.0, 0.4), (3.0, 9.0, 0.8)]])
    frags = run(screen, 12, 12)
    inside = np.asarray(frags.tri[..., 0]) == 0
    bary = np.asarray(frags.bary[..., 0, :])
    np.testing.assert_allclose(bary[inside].sum(-1), 1, atol=1e-6)
    py, px = np.mgrid[0:12, 0:12]
    recon = bary @ np.asarray(screen[0, :, :2])
    np.testing.assert_allclose(recon[inside], np.stack([px, py], -1)[inside], atol=1e-5)
    np.testing.assert_allclose(
        np.asarray(frags.depth[..., 0])[inside],
        (bary @ np.array([0.2, 0.4, 0.8]))[inside],
        atol=1e-6,
    )


@pytest.mark.slow
@pytest.mark.parametrize("T", [50, 1 << 16])  # packed keys; T too large to pack: float keys
def test_select_top_quantised_keys_keep_order_and_ties(T):
    rng = np.random.default_rng(3)
    n_pix, n = 40, 600
    # Distinct (pixel, triangle) fragments, as the rasterizer makes; pixel n_pix: no fragment.
    cell = rng.choice((n_pix + 1) * min(T, 100), n, replace=False)
    pix = jnp.asarray(cell // min(T, 100), jnp.int32)
    tri = jnp.asarray(cell % min(T, 100) * (T // min(T, 100)), jnp.int32)
    # Keys on a grid of 1e-3 in [0, 3]: far coarser than the quantisation, with exact ties.
    key = jnp.asarray(rng.integers(0, 3001, n) / 1000.0, jnp.float32)

    def chunks(i):  # visited in 7 loop steps of 86 fragments (the last one padded)
        take = lambda a, fill: jnp.pad(a, (0, 2), constant_values=fill)[i * 86 + jnp.arange(86)]  # noqa: E731
        return take(pix, n_pix), take(key, 0), take(tri, 0)

    n_chunks = jnp.asarray(7)
    exact = raster.select_top(chunks, n_chunks, n_pix, T, 4)
    packed = raster.select_top(chunks, n_chunks, n_pix, T, 4, key_range=(0.0, 3.0))
    np.testing.assert_array_equal(np.asarray(packed), np.asarray(exact))
    _, runner_up = raster.select_top(
        chunks, n_chunks, n_pix, T, 4, key_range=(0.0, 3.0), spare=True
    )
    counts = np.bincount(np.asarray(pix), minlength=n_pix + 1)[:n_pix]
    np.testing.assert_array_equal(np.asarray(runner_up) < T, counts > 4)
    # Against a sort, pixel by pixel: key descending, then the lower triangle.
    p, k, t = np.asarray(pix), np.asarray(key), np.asarray(tri)
    for q in range(n_pix):
        mine = sorted(zip(-k[p == q], t[p == q]))[:4]
        want = [tt for _, tt in mine] + [T] * (4 - len(mine))
        assert list(np.asarray(packed)[q]) == want
        fifth = sorted(zip(-k[p == q], t[p == q]))[4:5]
        assert int(runner_up[q]) == (fifth[0][1] if fifth else T)


def test_fragments_record_their_layout_and_check_it():
    """One Fragments type: dense (what rasterize returns) or listed rows, which the type
    records and checks; listed rows carry their pixels and the image's shape."""
    fields = dict(
        tri=jnp.zeros((2, 1), jnp.int32),
        weight=jnp.zeros((2, 1)),
        bary=jnp.zeros((2, 1, 3)),
        depth=jnp.ones((2, 1)),
        background=jnp.ones(2),
        truncated=jnp.zeros((), jnp.int32),
        n_triangles=1,
    )
    rows = raster.Fragments(**fields, pixel=jnp.array([0, 3]), image_shape=(2, 2), layout="rows")
    assert rows.listed and rows.layout == "rows"
    dense = raster.no_fragments(3, 2, 1, jnp.float32)
    assert dense.layout == "dense" and not dense.listed and dense.tri.shape == (2, 3, 1)
    with pytest.raises(ValueError, match="one of"):
        raster.Fragments(**fields, layout="sparse")
    with pytest.raises(ValueError, match="pixel and image_shape"):
        raster.Fragments(**fields, layout="rows")
    with pytest.raises(ValueError, match="pixel and image_shape"):
        raster.Fragments(**fields, pixel=jnp.array([0, 3]), image_shape=(2, 2))
