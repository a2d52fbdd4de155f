"""Numerically safe primitives: finite values and finite gradients for every finite input."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _tiny(dtype):
    return jnp.finfo(dtype).tiny


def above_small(x):
    """x (>= 0), raised to ``tiny ** (1/4)`` where it is below (3e-10 in float32, 1e-77 in
    float64): a denominator. For x down to tiny, 1 / x is finite, but the derivative of
    a / x, -a / x^2, is not; from this floor on both are (with room for the factors they
    meet), so that a quotient whose denominator falls towards 0 (a coverage, a key, a fade's
    width) never has an infinite or NaN derivative. Continuous; the quotient differs from
    the exact one only where the denominator is below the floor."""
    return jnp.maximum(x, jnp.finfo(x.dtype).tiny ** 0.25)


def _inverse_length(sq):
    """1 / sqrt(sq), and 0 (with zero gradient) where sq = 0."""
    positive = sq > 0
    return jnp.where(positive, 1 / jnp.sqrt(jnp.where(positive, sq, 1)), 0)


def safe_normalize(v, axis=-1):
    """v / |v|, and 0 (with zero gradient) where v = 0.

    A zero-length normal has no direction: it shades as a surface that faces neither the
    light nor the eye (the sign rule then drops every light), never as NaN.
    """
    if axis in (-1, v.ndim - 1) and v.shape[-1] == 3:
        return jnp.stack(safe_normalize_components([v[..., 0], v[..., 1], v[..., 2]]), axis=-1)
    return v * _inverse_length(jnp.sum(v * v, axis=axis, keepdims=True))


def safe_normalize_components(xyz):
    """``safe_normalize`` of a 3-vector given as its three components (arrays of one
    shape), returned the same way. Written out rather than as a reduction over a trailing
    axis of 3, which is slow on the CPU; in gradients, separate components run several
    times faster still."""
    x, y, z = xyz
    inv = _inverse_length(x * x + y * y + z * z)
    return [x * inv, y * inv, z * inv]


def smooth_normalize_components(xyz, width):
    """xyz / s(|xyz|), s(r) = r for r >= width (exactly ``safe_normalize_components``) and
    (r^2 + width^2) / (2 width) below, C1 at r = width: a vector shorter than width
    shortens smoothly to 0 instead of turning over as it passes 0. width > 0 (1 is used
    where it is not)."""
    x, y, z = xyz
    squared = x * x + y * y + z * z
    w = jnp.where(width > 0, width, 1)
    inv = jnp.where(squared >= w * w, _inverse_length(squared), 2 * w / (squared + w * w))
    return [x * inv, y * inv, z * inv]


@jax.custom_jvp
def safe_pow(base, exponent):
    """base ** exponent for base in [0, 1] and exponent >= 0, as C's powf: 0 ** 0 = 1.

    Computed as exp(exponent * log(base)) where base > 0 (XLA's own power is about three
    times slower on the CPU), and set apart at base = 0: 1 when exponent = 0, else 0.
    Derivatives (a custom JVP, so forward and reverse mode both hold):
        d/d base     = exponent * base ** (exponent - 1)   (0 at base = 0)
        d/d exponent = base ** exponent * log(base)        (0 at base = 0)
    each formed from finite factors, never as 0 * Inf: where the power underflows to 0
    the derivatives are 0, and for base >= the smallest normal number and exponent <= 1e4
    every factor is finite. At base = 0 and 0 < exponent < 1 the true derivative in base
    is infinite; 0 stands in for it (the specular term's base R.E is clamped to [0, 1]
    and is 0 only where the highlight is absent).
    """
    return _pow_parts(base, exponent)[0]


def _pow_parts(base, exponent):
    positive = base > 0
    log_base = jnp.log(jnp.where(positive, base, 1))
    value = jnp.where(
        positive, jnp.exp(exponent * log_base), jnp.where(exponent == 0, 1, 0).astype(base.dtype)
    )
    return value, positive, log_base


@safe_pow.defjvp
def _safe_pow_jvp(primals, tangents):
    base, exponent = primals
    d_base, d_exponent = tangents
    value, positive, log_base = _pow_parts(base, exponent)
    # exponent * base ** (exponent - 1), as exp((exponent - 1) log base): finite for
    # base >= tiny, where 1 / base is at most 1 / tiny.
    slope = jnp.where(positive, exponent * jnp.exp((exponent - 1) * log_base), 0)
    return value, slope * d_base + value * log_base * d_exponent


def safe_sqrt(x):
    """sqrt(x) for x >= 0 whose gradient at x = 0 is 0 instead of Inf."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1)), 0)


def materialized(values, key=None):
    """``values`` (a pytree of arrays), computed once into memory before the gathers and
    scatters that read it.

    XLA on the CPU fuses the elementwise work that produces an array into each gather or
    scatter that reads it, so that work is redone for every read: the lighting of T x 3
    vertices for every pixel (Gouraud at 1024^2 ran about 20 times slower), the soft
    coverage of every fragment in every selection round (about 14 times slower). An
    optimization_barrier does not stop it; a conditional does. The predicate is false only
    when the first floating value is NaN, and then every floating result is NaN; with no
    floating leaf, when the first integer is -1 (which XLA cannot fold away), and then the
    values are returned as they are.

    key: an array whose first value the predicate tests instead (NaN, or -1 for integers:
    every floating result NaN). The predicate's fusion needs that one value; where it is the
    first of ``values``, XLA keeps the costly terms that value is made of as arrays of
    their own, to share them between the predicate and ``values`` (the smoothed sign rule's
    divisions, in shading): an input, or an array already in memory, costs nothing.
    """
    leaves = jax.tree_util.tree_leaves(values)
    floats = [a for a in leaves if jnp.issubdtype(a.dtype, jnp.floating)]
    first = (floats or leaves)[0] if key is None else jnp.asarray(key)
    first = first.reshape(-1)[0]
    keep = first == first if jnp.issubdtype(first.dtype, jnp.floating) else first != -1

    def poisoned(v):
        return jax.tree_util.tree_map(
            lambda a: jnp.full_like(a, jnp.nan) if jnp.issubdtype(a.dtype, jnp.floating) else a, v
        )

    return jax.lax.cond(keep, lambda v: v, poisoned if floats else lambda v: v, values)


def materialized_value(values):
    """``values`` (a pytree of arrays) computed once into memory, as ``materialized``
    computes them (key: its first floating value), while their derivatives pass through
    untouched: the conditional is in the primal program only, not in a JVP, a Jacobian or
    a gradient (there, it made a soft vertex gradient about 3% slower for nothing)."""
    leaves, treedef = jax.tree_util.tree_flatten(values)
    return jax.tree_util.tree_unflatten(treedef, _value_barrier(leaves))


@jax.custom_jvp
def _value_barrier(values):
    return materialized(values)


@_value_barrier.defjvp
def _value_barrier_jvp(primals, tangents):
    return _value_barrier(primals[0]), tangents[0]


def materialized_gradient(values):
    """``values`` (a pytree) unchanged, but the derivatives flowing through them, forward
    or backward, are computed once into memory.

    The counterpart of ``materialized`` for gradients: XLA on the CPU would fuse the whole
    backward pass of what reads ``values`` into each of the fusions that produce their
    cotangents, and redo it in every one (soft fragments' vertex gradient: six times, and
    1.7 times as long at 256 x 256). The values themselves stay free to fuse. A custom JVP, so
    that forward mode (LM's Jacobians) works too; the tangents pass through a conditional,
    whose predicate is false only when the first floating value is NaN (then they are 0).
    """
    leaves, treedef = jax.tree_util.tree_flatten(values)
    floating = [i for i, a in enumerate(leaves) if jnp.issubdtype(a.dtype, jnp.floating)]
    for i, a in zip(floating, _tangent_barrier([leaves[i] for i in floating])):
        leaves[i] = a
    return jax.tree_util.tree_unflatten(treedef, leaves)


@jax.custom_jvp
def _tangent_barrier(values):
    return values


@_tangent_barrier.defjvp
def _tangent_barrier_jvp(primals, tangents):
    (values,), (dots,) = primals, tangents
    first = values[0].reshape(-1)[0]
    return values, jax.lax.cond(first == first, lambda v: v, lambda v: [a * 0 for a in v], dots)
