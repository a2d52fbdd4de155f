"""A generic per-pixel top-K over fragments visited in chunks: the pure-JAX path's z-buffer
(K = 1, exact keys) and soft candidate choice (quantised keys), where no CPU kernel runs."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..safe import materialized


def _id_bits(T: int) -> int:
    """The low bits of a packed key (``select_top``) that hold a triangle's rank, T triangles."""
    return max(1, int(T).bit_length())


def packed_levels(T: int) -> int:
    """How many levels (2^b - 1) a quantised key of ``select_top`` has for T triangles: the
    triangle ids take the lower bits of an int32's 31 (``_id_bits``) and the key the upper
    b; 0 where that leaves fewer than 16 bits, and keys are then compared exact. Packed keys
    closer than KEY_RANGE's width / levels count as equal."""
    key_bits = 31 - _id_bits(T)
    return (1 << key_bits) - 1 if key_bits >= 16 else 0


def select_top(fragments_of, n_chunks, n_pix: int, T: int, K: int, key_range=None, spare=False):
    """Per pixel, the K fragments with the largest key, best first: (n_pix, K) triangle ids.

    fragments_of(i) gives chunk i's fragments (pix, key, tri), flat arrays of one static
    size; pix == n_pix marks a non-fragment. Each (pixel, triangle) occurs at most once.
    n_chunks may be traced. Ties go to the lower triangle index (the earlier triangle).
    Slots with no fragment hold T. Each of the K rounds keeps, per pixel, the best fragment
    below the previous round's, over every chunk: chunk 0 in straight-line code, evaluated
    once for all rounds (most scenes need no other; XLA's CPU code runs several times slower
    inside a loop), the others in a loop whose trip count is traced, evaluated again in
    every round (the cost of soft mode on large scenes). spare: one more round, returned as
    (n_pix,) triangle ids: each pixel's best fragment after the K (T where it had no more).

    key_range: None for exact float keys: a round is two visits, a scatter-max of the key and
    a scatter-min of the triangle among the fragments at that maximum (the hard z-buffer).
    (lo, hi): the keys of live fragments lie in [lo, hi], and they may be quantised: when
    the triangle ids leave at least 16 of an int32's 31 bits, each key becomes
    floor((key - lo) / (hi - lo) * (2^b - 1)) in the upper b bits and the triangle's rank
    from the top in the lower bits, so that a round is one scatter-max; keys closer than
    (hi - lo) / 2^b count as equal.
    """
    levels = packed_levels(T)
    packed = key_range is not None and levels > 0
    if packed:
        lo, hi = key_range
        tri_bits = _id_bits(T)
        low_mask = (1 << tri_bits) - 1

        def prepare(pix, key, tri):
            q = jnp.floor((key - lo) * (levels / (hi - lo)))
            q = jnp.clip(jnp.where(jnp.isfinite(q), q, 0), 0, levels).astype(jnp.int32)
            # Larger is better in both parts: the key, then the lower triangle index.
            return pix, jnp.where(pix < n_pix, (q << tri_bits) | (low_mask - tri), -1)

    else:

        def prepare(pix, key, tri):
            return pix, key, tri

    # Only what the rounds read is materialised: XLA would recompute it in every scatter.
    def chunk(i):
        return materialized(prepare(*fragments_of(i)))

    first = chunk(0)

    def over_chunks(body, init):
        return jax.lax.fori_loop(1, n_chunks, lambda i, c: body(chunk(i), c), body(first, init))

    rounds = K + 1 if spare else K
    if packed:

        def packed_round(prev):
            def best_below(frags, best):
                pix, p = frags
                if prev is not None:  # unique (pixel, triangle): exactly the winners drop
                    p = jnp.where(p < prev.at[pix].get(mode="fill", fill_value=-1), p, -1)
                return best.at[pix].max(p, mode="drop")

            best = over_chunks(best_below, jnp.full((n_pix,), -1, jnp.int32))
            return best, jnp.where(best >= 0, low_mask - (best & low_mask), T)

        first_round, later_round = packed_round(None), packed_round
    else:

        def exact_round(prev):
            def below(frags):
                pix, key, tri = frags
                if prev is not None:  # (key, -tri) lexicographically below the last winner
                    prev_key, prev_tri = prev
                    pk = prev_key.at[pix].get(mode="fill", fill_value=-jnp.inf)
                    pt = prev_tri.at[pix].get(mode="fill", fill_value=T)
                    pix = jnp.where((key < pk) | ((key == pk) & (tri > pt)), pix, n_pix)
                return pix, key, tri

            def best_key(frags, best):
                pix, key, _ = below(frags)
                return best.at[pix].max(key, mode="drop")

            def best_tri(frags, best):
                pix, key, tri = below(frags)
                at = key == key_max.at[pix].get(mode="fill", fill_value=-jnp.inf)
                return best.at[jnp.where(at, pix, n_pix)].min(tri, mode="drop")

            key_max = over_chunks(best_key, jnp.full((n_pix,), -jnp.inf, first[1].dtype))
            tri = over_chunks(best_tri, jnp.full((n_pix,), T, jnp.int32))
            return (key_max, tri), tri

        first_round, later_round = exact_round(None), exact_round
    # The first round in straight-line code (it filters nothing), the others in a scan:
    # compile time does not grow with K.
    carry, ids = first_round
    _, later = jax.lax.scan(lambda c, _: later_round(c), carry, length=rounds - 1)
    chosen = jnp.concatenate([ids[None], later])  # (rounds, n_pix)
    ids = jnp.moveaxis(chosen[:K], 0, -1)
    return (ids, chosen[K]) if spare else ids
