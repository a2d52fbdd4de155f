"""Soft coverage: fragments whose weights are smooth functions of the geometry.

For a pixel centre p and a triangle with signed distance d (pixels; positive inside) from p
to its boundary, screen depth z at p (from the triangle's plane with barycentrics clipped to
the triangle, as SoftRas does) and normalised inverse depth z' = (z_far - z) / (z_far -
z_near) in [0, 1] (1 nearest; z_near, z_far the scene's depth range):

    coverage      D_k   = S((1 + d_k / sigma) / 2), S the smootherstep (``coverage``)
    depth order   P_jk  = sigmoid((z'_j - z'_k) / gamma)  soft "j is nearer than k": the
                          softmax of z' / gamma over the pair {j, k}
    transmittance T_k   = 1 - min(1, sum_{j != k} D_j P_jk)   what the others leave of k
    weights       w_k   = alpha D_k T_k / sum_j D_j T_j
    alpha               = min(1, sum_k D_k)       (coverage of the union of the candidates)
    pixel         C     = sum_k w_k C_k + (1 - alpha) C_bg   (the background term)

Where the candidates hide each other almost entirely (three or more layers that coincide, or
a fan of triangles around a vertex at the pixel, each covering about half of it), every T_k
can be 0 or nearly so. A floor f = max(0, FLOOR_BELOW - r) is then added to each T_k, where
r = sum_k D_k T_k / alpha is the visible fraction of the pixel's coverage (1 for a pixel
whose nearest layer covers it, 0 where all are hidden): the weights then split the pixel by
coverage, and they change at most at a rate of about 1 / FLOOR_BELOW with the T_k (a kink
where r = FLOOR_BELOW). Elsewhere (r >= FLOOR_BELOW) a fully hidden candidate weighs exactly
0, and the compact layout (``raster.compact``) does not shade it. (Before, a floor of 1e-6
faded in where the mean transmittance sum_k D_k T_k / sum_k D_k fell below 1e-3: the weights
were then a ratio of T_k of order 1e-5, and on the course's teapot at K = 8 the lid knob's
fan of triangles at pixel (60, 122) changed by 0.18 (its channels' sum) within 2e-7 scene
units of camera motion.)

The coverage is a documented equivalent of SoftRas's sigmoid(d / sigma): the same shape
(1/2 on the edge, D(d) + D(-d) = 1), but exactly 0 beyond sigma outside and 1 beyond sigma
inside, so there is no cut-off to choose, bounding boxes grow by sigma only (not by the
~9 sigma where a sigmoid becomes negligible), and the band where soft and hard differ is
2 sigma wide instead of ~10 sigma (pot4.p at sigma = 0.01 px, gamma = 1e-4: the sigmoid
left 0.35% of the pixels more than 1/255 off the hard image, the smoothstep 0.064%).

Why not SoftRas's single softmax over l_k = log D_k + z'_k / gamma (and a background
logit)? There a faint nearer triangle takes a covered pixel whenever D exp(delta z' / gamma)
beats the covering one, i.e. within sigma delta z' / gamma pixels of every silhouette
(measured on pot4.cam.p with sigmoid coverage at sigma = 0.01, gamma = 0.003: 0.38% of the
pixels off by more than 1/255; with this aggregation and coverage at gamma = 1e-4, 0.027%),
and its alpha 1 - prod (1 - D_k) lets the background through a quarter of every seam
between two triangles (D = 1/2 each). Here a faint triangle is weighed
by its own coverage, two triangles meeting at a seam share the pixel (D_A + D_B = 1 there),
a seam hides what is behind it, and a nearer triangle's soft edge blends with what it covers.
As sigma and gamma go to 0, D, P and alpha go to 0 or 1 and the pixel to the nearest
covering triangle: the hard image.

Thin triangles: coverage depends on the distance to the boundary only, so a sliver (or a
triangle whose vertices are collinear in model space but, after the float projection, not
exactly on screen) shows as a line of coverage up to 1/2 whatever its width; only an exactly
zero screen area draws nothing.

Candidates: a pixel keeps the K of largest selection key D (2 + z') (coverage first, then
nearness) and notes the best one after them, the runner-up. Each kept candidate's coverage
is scaled by ``fade``, a smoothstep of its key's margin over the runner-up's (relative,
FADE, for partial coverage; at most DEPTH_FADE gamma, the depth order's own span, between
layers that cover the pixel fully), so that a candidate has faded to 0 by the time its key
falls to the runner-up's and they swap: the image is continuous where the K kept change.
Pixels with K candidates or fewer are not faded. The price: where more than K candidates
have keys that close, the last kept ones count for less, and with K = 1 the background
shows through a pixel whose two best layers are that close (use K >= 2 where layers nearly
coincide). The fade goes to a step as gamma goes to 0 (and partial coverage to a band of
2 sigma), so soft still converges to hard.

Discontinuities left, all of them hard geometry: a triangle with a vertex crossing behind
the eye, or with exactly zero screen area, draws nothing. Besides: in float32 the selection
keys are quantised (``topk.select_top``), so two candidates whose keys differ by less
than a quantum (3 / 2^16 or finer) may be kept in the wrong order, a jump of at most about
a quantum / FADE in their coverage (float64 keys are exact). Soft fragments carry
SIGN_WIDTH gamma as their ``sign_width``: shading smooths the lighting's sign rule over
|N.L|, |N.E| below it (``lighting.sign_gate``), where the hard rule switches a light off
with a jump. Coverage has compact support, so there is no jump at its reach, and binning
never cuts off a triangle whose coverage of a pixel is above 0. Phong normals interpolated
between nearly opposite vertex normals (the course's teapot has such triangles at its
poles) pass close to 0, where N / |N| turns over (and has no direction at 0 itself); soft
fragments' sign_width also smooths that (``lighting.renormalize``: below it the normal
shortens to 0). On a sliver (the teapot's lid knob has triangles with an edge of 0.006
pixels between opposite normals) the clipped barycentrics cross the sliver within its
thickness, so its shading would change that fast: soft fragments are shaded at points
moved towards the centroid on triangles thinner than sigma (``shading_barycentrics``),
which bounds the rate by about 1 / sigma (depth and coverage keep the clipped ones).

Kinks (continuous, one-sided derivatives): d where the nearest edge changes (its gradient at
d = 0 exactly is 0), the clipped barycentrics where a clip starts, min(1, .) in T and alpha,
the floor where r = FLOOR_BELOW, and the depth range (z_near, z_far: a min and a max over
vertices) where two vertices tie for nearest or farthest (JAX splits the gradient between
them). Besides, the runner-up's key (a max over the candidates not kept) has a kink wherever
two of them swap, and every kept candidate's fade inherits it. These kinks crowd where
several triangles meet at a pixel: there each one's coverage is about 1/2 (coverage follows
the distance to the boundary), so their sum passes 1 (the min(1, .) kinks) and their keys
nearly tie (the runner-up kinks). Inside a sliver the nearest edge changes along its medial
axis, half its thickness from either edge: at the teapot's lid knob (pot4.cam.p, pixel
(60, 122)) those kinks of d, in three slivers a few thousandths of a pixel thick, set the
error of the field of view's derivative at K = 4 and 8 (the pixel lies inside triangle 680,
0.0022 pixels thick there, whose d peaks at 0.0011 on the medial axis). Where a pixel
outside a triangle seen nearly edge-on starts a clip, the depth's kink is amplified by 1 /
(4 gamma) in the depth order (pixel (103, 225) at K = 8, camera x: triangle 577's z' slope
goes from -11.4 to 0.24 per scene unit, its weight's from -699 to 8). At steps wider than
the kinks' spacing, central differences there disagree with the derivative although the
image is continuous (``python -m bench.gradcheck_pot4`` splits the error between the pixels
with more than K candidates and the rest).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array

from ..safe import above_small, materialized_gradient, materialized_value, safe_sqrt

CUTOFF = 1.0  # coverage reaches sigma * CUTOFF pixels outside a triangle, and no further
# Where less than this fraction of a pixel's coverage is visible (all its candidates nearly
# hidden), a floor of the shortfall is added to each transmittance (module docstring).
FLOOR_BELOW = 0.1


class Triangles(NamedTuple):
    """Per-triangle set-up of ``soft_terms``: each field a tuple of 3 arrays (one per edge
    or vertex) or an array, all of one shape (...).

    Edge k runs from vertex k+1 to vertex k+2 (it is opposite vertex k). ``inv_length2`` is
    1 / |edge|^2 (1 for a zero-length edge), ``inv_area2`` 1 / (twice the signed area) (1
    where it is 0), ``ok`` False for zero-area triangles.
    """

    xa: tuple
    ya: tuple
    ex: tuple
    ey: tuple
    inv_length2: tuple
    inv_area2: Array
    z: tuple
    ok: Array


def triangles(x, y, z) -> Triangles:
    """The set-up of triangles with vertex coordinates x, y, z (each a sequence of 3 arrays
    of one shape, vertex by vertex). Written per vertex, not as a trailing axis of 3: XLA's
    CPU loops then run over contiguous arrays (3 to 4 times faster)."""
    x0, x1, x2 = x
    y0, y1, y2 = y
    area2 = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    ok = area2 != 0
    xa, ya, ex, ey, inv_length2 = [], [], [], [], []
    for a, b in ((1, 2), (2, 0), (0, 1)):
        dx, dy = x[b] - x[a], y[b] - y[a]
        length2 = dx * dx + dy * dy
        xa.append(x[a])
        ya.append(y[a])
        ex.append(dx)
        ey.append(dy)
        inv_length2.append(1 / jnp.where(length2 > 0, length2, 1))
    inv_area2 = 1 / jnp.where(ok, area2, 1)  # E / area2: the barycentrics, either winding
    return Triangles(
        tuple(xa), tuple(ya), tuple(ex), tuple(ey), tuple(inv_length2), inv_area2, tuple(z), ok
    )


def soft_terms(tri: Triangles, px, py, materialize=False):
    """Signed distance, clipped barycentrics and depth of triangles at points.

    tri: ``triangles(...)``; px, py: points, broadcastable against its arrays. Returns d, the
    signed distance from the point to the triangle's boundary (positive inside), bary (a
    tuple of 3) clipped to the triangle and renormalised (equal to the plane's barycentrics
    inside), z interpolated with them, and ok, False for zero-area triangles.

    materialize: the three barycentrics and squared edge distances into memory before d, z
    and the clipped barycentrics are made of them (``safe.materialized_value``). XLA's CPU
    code otherwise fuses them, and the set-up they read, into each of those results and
    redoes them there: a soft render (``soft.soft_fragments``, K + 1 candidates a pixel)
    then took 1.08 to 1.2 times as long (the teapot at 256 px, 2026-12-21). Left off where
    the terms are computed per (triangle, tile) pair in a loop (``soft.select_soft``'s
    pure-JAX path), which reads them once.
    """
    distances, bary = [], []
    for k in range(3):
        ex, ey = tri.ex[k], tri.ey[k]
        rx, ry = px - tri.xa[k], py - tri.ya[k]
        bary.append((ex * ry - ey * rx) * tri.inv_area2)  # positive inside
        t = jnp.clip((rx * ex + ry * ey) * tri.inv_length2[k], 0, 1)
        qx, qy = rx - t * ex, ry - t * ey
        distances.append(qx * qx + qy * qy)
    # Their gradients once into memory (``safe.materialized_gradient``): each set-up field's
    # cotangent would otherwise redo the backward pass of what follows.
    bary, distances = materialized_gradient((bary, distances))
    if materialize:
        bary, distances = materialized_value((bary, distances))
    inside = (bary[0] > 0) & (bary[1] > 0) & (bary[2] > 0)
    dist = safe_sqrt(jnp.minimum(jnp.minimum(distances[0], distances[1]), distances[2]))
    d = jnp.where(inside, dist, -dist)
    clipped = [jnp.maximum(b, 0) for b in bary]
    total = clipped[0] + clipped[1] + clipped[2]
    inv_total = 1 / jnp.where(total > 0, total, 1)
    clipped = tuple(c * inv_total for c in clipped)
    z0, z1, z2 = tri.z
    z_at = z0 + clipped[1] * (z1 - z0) + clipped[2] * (z2 - z0)
    return d, clipped, z_at, tri.ok


def thin(tri: Triangles, sigma):
    """How far a triangle's shading point moves to its centroid (``shading_barycentrics``):
    1 - S(h / sigma), S the smoothstep on [0, 1] and h its smallest height (twice its area
    over its longest edge, pixels); 0 from h = sigma up, 1 for a zero-area triangle."""
    l0, l1, l2 = tri.inv_length2  # 1 / |edge|^2
    inv_longest2 = jnp.minimum(jnp.minimum(l0, l1), l2)
    height = jnp.sqrt(inv_longest2) / jnp.abs(tri.inv_area2)  # |twice the area| / longest edge
    t = jnp.where(tri.ok, jnp.clip(height / sigma, 0, 1), 0)
    return 1 - t * t * (3 - 2 * t)


def shading_barycentrics(bary, tri: Triangles, sigma):
    """The point a soft fragment is shaded at: its clipped barycentrics, moved towards the
    centroid on triangles thinner than sigma (``thin``). Across a triangle of height h the
    barycentrics change by 1 / h a pixel, so on a sliver (the teapot's lid knob has a
    triangle 0.006 pixels thin at one end) its Phong normal turns within that, and so does
    its colour: continuous, but steeper than any step of a gradient check. Moved
    to the centroid, a thin triangle shades as one colour; its blend is smooth in its
    vertices, it changes nothing on triangles at least sigma high, and none at all as sigma
    goes to 0."""
    lam = thin(tri, sigma)
    return tuple(b + lam * (1 / 3 - b) for b in bary)


def depth_range(screen, in_front):
    """(z_near, z_far) over the vertices of triangles in front of the eye.

    They move with the geometry (their gradient goes to the nearest and farthest vertex), so
    that gradients are those of the function rendered.
    """
    z = screen[..., 2]
    front = in_front[:, None]
    near = jnp.min(jnp.where(front, z, jnp.inf))
    far = jnp.max(jnp.where(front, z, -jnp.inf))
    near = jnp.where(jnp.isfinite(near), near, 0)
    far = jnp.where(jnp.isfinite(far), far, 1)
    return near, far


def inverse_depth(z, near, far):
    """z' = (far - z) / (far - near): 1 at the nearest vertex, 0 at the farthest."""
    span = far - near
    return (far - z) / jnp.where(span > 0, span, 1)


def coverage(d, sigma):
    """D = S((1 + d / sigma) / 2), S the smootherstep 6t^5 - 15t^4 + 10t^3 on [0, 1].

    0 for d <= -sigma, 1 for d >= sigma, 1/2 on the edge, S(x) + S(-x) = 1 (two triangles
    sharing an edge cover its pixels exactly once), twice continuously differentiable.
    """
    t = jnp.clip((1 + d / sigma) / 2, 0, 1)
    return t * t * t * (t * (6 * t - 15) + 10)


KEY_RANGE = (0.0, 3.0)  # of selection_key
FADE = 1 / 8  # relative key margin over the runner-up below which a partly covering candidate fades
DEPTH_FADE = 8  # ... and in gammas, for full coverage: the depth order's span from 2% to 98%
# Shading soft fragments smooths the lighting's sign rule over |N.L|, |N.E| below this many
# gammas (0.1 at the default gamma 0.01, about 6 degrees from grazing). At 1 gamma the
# gate's narrow bands dominated LM's Jacobian: the 48x48 field-of-view fit stopped 2.1
# degrees off (test_soft_mode_fits_the_field_of_view); at 10 it converges.
SIGN_WIDTH = 10


def selection_key(d, z_prime, sigma):
    """Which K candidates a pixel keeps: D (2 + z'), coverage first, then nearness (z' in
    [0, 1]); in KEY_RANGE, and 0 where the coverage is 0."""
    return key_of_coverage(coverage(d, sigma), z_prime)


def key_of_coverage(covered, z_prime):
    """``selection_key`` from the coverage D itself: D (2 + z')."""
    return covered * (2 + z_prime)


def fade(key, runner_up_key, covered, gamma):
    """How much of each kept candidate's coverage counts (K, ...): a smoothstep of its key's
    margin over the best candidate not kept, key - runner_up_key, over a width of
    FADE * key (a relative margin) where the candidate's coverage D (``covered``) is
    partial, narrowing to min(FADE * key, DEPTH_FADE * gamma) as D reaches 1. A candidate
    about to leave the K kept (its key down to the runner-up's) has faded to 0, and one
    entering starts from 0, so that the image is continuous where the K change: any width
    that is positive and continuous would do, and this one keeps the limit. Between layers
    that cover the pixel fully the keys differ by their z' alone; a relative width would
    fade the nearest of them whenever the pixel holds more than K layers within
    FADE * (2 + z') of its depth (the body and the far wall of a teapot), so that what it
    hides showed through, whatever sigma and gamma. DEPTH_FADE gamma in z' is the span over
    which the depth order itself (``aggregate``) goes from 2% to 98%, and goes to 0 with
    it: soft converges to hard.

    The runner-up's key is 0 where there is none: every key is then above it by itself, so
    that a pixel with K candidates or fewer is not faded, and a runner-up whose coverage
    falls to 0 (leaving the candidates) makes no jump. Where a key is 0 the candidate's
    coverage is 0 and the fade does not matter (1). A width below ``safe.above_small``'s floor
    (a key under 3e-9 in float32) counts as the floor: the margin's derivative would
    otherwise overflow to Inf and NaN (found on a teapot pose fit, at a candidate of coverage
    3.5e-19). Such a faint candidate then fades even with no runner-up, continuously; its
    coverage is below 2e-9."""
    relative = FADE * key
    width = relative * (1 - covered) + jnp.minimum(relative, DEPTH_FADE * gamma) * covered
    positive = width > 0  # where key > 0 (and gamma > 0)
    margin = (key - runner_up_key) / above_small(width)
    t = jnp.where(positive, jnp.clip(margin, 0, 1), jnp.where(key > 0, key > runner_up_key, 1))
    return t * t * (3 - 2 * t)


UNROLLED_UP_TO = 8  # K up to which the pairwise depth test is written out (above: a loop)


def _occlusion_unrolled(D, z_prime, gamma):
    """occlusion (K, ...) as K (K - 1) / 2 sigmoids written out, each pair once: compiles
    in time K^2, and runs fastest (XLA fuses it into one loop over the pixels)."""
    K = D.shape[0]
    # The candidates by jnp.unstack, not D[j]: indexing's gradient is a zero-padded copy of
    # all K per use (K^2 of them here), unstack's one stack.
    D, z_prime = jnp.unstack(D), jnp.unstack(z_prime)
    occlusion = [jnp.zeros_like(D[0]) for _ in range(K)]
    for j in range(K):
        for k in range(j + 1, K):
            P_jk = jax.nn.sigmoid((z_prime[j] - z_prime[k]) / gamma)
            occlusion[k] = occlusion[k] + D[j] * P_jk
            occlusion[j] = occlusion[j] + D[k] * (1 - P_jk)
    return jnp.stack(occlusion)


def _occlusion_looped(D, z_prime, gamma):
    """occlusion (K, ...) in a loop over the offset o = 1 .. K // 2 within a pair (j, j + o
    mod K): each step takes the K pairs at that offset at once, K rows, so that every pair's
    sigmoid is computed once (as in the unrolled form, P_kj = 1 - P_jk), no row is wasted and
    no step sums over the candidates (at o = K / 2, K even, the pairs (j, j + K / 2) and
    (j + K / 2, j) are one pair: the rows j >= K / 2 are masked). Compiles in constant
    time; the gradient recomputes each step (``jax.checkpoint``), so that memory stays K x
    the pixels, not K^2. A loop over k that summed the K terms of one candidate at a time
    ran 5 to 6 times slower at K = 16 and 64 (2026-12-20, 256 x 256)."""
    K = D.shape[0]
    j = jnp.arange(K).reshape((K,) + (1,) * (D.ndim - 1))
    z_twice, D_twice = jnp.concatenate([z_prime, z_prime]), jnp.concatenate([D, D])

    @jax.checkpoint
    def step(occlusion, o):
        z_far = jax.lax.dynamic_slice_in_dim(z_twice, o, K)  # row j: candidate j + o (mod K)
        D_far = jax.lax.dynamic_slice_in_dim(D_twice, o, K)
        pair = (2 * o < K) | (j < o)  # at o = K / 2, each pair once
        P = jax.nn.sigmoid((z_prime - z_far) / gamma)  # P_{j, j+o}: j is nearer than j + o
        occlusion = occlusion + jnp.where(pair, D_far * (1 - P), 0)
        onto_far = jnp.where(pair, D * P, 0)  # what j hides of j + o, in row j
        # ... added to row j + o (mod K): the rows rotated by o (row k gets onto_far[k - o])
        rotated = jnp.concatenate([onto_far, onto_far])
        return occlusion + jax.lax.dynamic_slice_in_dim(rotated, K - o, K), None

    return jax.lax.scan(step, jnp.zeros_like(D), jnp.arange(1, K // 2 + 1))[0]


def aggregate(covered, z_prime, gamma, faded=None):
    """Fragment weights (K, ...) and background weight (...) from K candidates, each of
    covered (their ``coverage``, 0 for invalid slots) and z_prime (K, ...): the candidates
    on the leading axis, so that each is a contiguous array. faded: ``fade`` (K, ...),
    which scales each candidate's coverage.

    See the module docstring for the formulas; invalid slots weigh exactly 0. The two
    divisions (by the sum of coverage and by the sum of omega) take denominators below
    ``safe.above_small``'s floor as the floor, so that a pixel covered only faintly has
    finite derivatives.
    """
    K = covered.shape[0]
    D = covered
    if faded is not None:
        D = D * faded
    # occlusion_k = sum_{j != k} D_j P_jk, with P_jk = sigmoid((z'_j - z'_k) / gamma) the
    # soft "j is nearer than k" (a two-way softmax of z' / gamma) and P_kj = 1 - P_jk.
    # z_prime should be materialised (``safe.materialized``): computed inside this fusion,
    # XLA's CPU code may contract z'_j and z'_k into multiply-adds differently, so that
    # z'_j - z'_k is a few ulp instead of 0 for coincident layers, which then no longer hide
    # each other exactly.
    occlusion = (_occlusion_unrolled if K <= UNROLLED_UP_TO else _occlusion_looped)(
        D, z_prime, gamma
    )
    transmittance = 1 - jnp.minimum(occlusion, 1)
    # The floor only where less than FLOOR_BELOW of the coverage is visible (the candidates
    # hide each other almost entirely): elsewhere a fully hidden fragment weighs exactly 0,
    # so that compact fragments (``raster.compact``) leave it out.
    sum_D = _sum_over_candidates(D)
    visible = _sum_over_candidates(D * transmittance)
    alpha = jnp.minimum(sum_D, 1)
    floor = jnp.maximum(0, FLOOR_BELOW - visible / above_small(alpha))
    omega = D * (transmittance + floor)
    total = _sum_over_candidates(omega)
    scale = alpha / above_small(total)
    return omega * scale, 1 - alpha


def _sum_over_candidates(a):
    """sum_k a[k] over the leading axis, added in order up to UNROLLED_UP_TO terms (as the
    pairwise terms are), by halves beyond (a tree of depth log2 K): a chain of K adds fused
    into one XLA loop compiles in time far above linear in K, and on the CPU a reduction
    goes to YNNPACK's library call (XLA's default there): the two in ``aggregate`` took
    about a fifth of a soft render at K = 16, 256 x 256 (profiled 2026-12-21)."""
    if a.shape[0] <= UNROLLED_UP_TO:
        first, *rest = jnp.unstack(a)  # not a[k]: see _occlusion_unrolled
        return sum(rest, first)
    while a.shape[0] > 1:
        half = a.shape[0] // 2
        low, high, odd = jnp.split(a, [half, 2 * half])  # not slices: see _occlusion_unrolled
        a = jnp.concatenate([low + high, odd]) if odd.shape[0] else low + high
    return a.reshape(a.shape[1:])
