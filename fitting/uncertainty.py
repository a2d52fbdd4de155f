"""Identifiability and standard errors at a solution, from the residual's Jacobian.

    J = d r / d q  (m x n, q the statistical coordinates: ``params``)
    columns scaled to unit length: J_s = J D^-1, D = diag |J_j|, whose singular values do
        not depend on the parameters' units;
    rank = #{sigma_i > RANK_RTOL sigma_max}, condition = sigma_max / sigma_min;
    null directions: the right singular vectors of the sigmas below the tolerance,
        in named components;
    covariance (Gauss-Newton): s^2 (J^T J)^-1, s^2 = |r|^2 / (m - n) the residual variance,
        on the identifiable subspace; standard error = sqrt of its diagonal.

A component is "insensitive" when a relative change of it moves the image 1e4 times less than
the most visible component's does (|J_j| max(|q_j|, 1e-3), unscaled): spec where Ks is 0.

A standard error is marked meaningful when its component is identifiable (not in a null
direction), not at the edge of its range, and the fit has more residuals than parameters.
It assumes independent residuals of equal variance: with a noiseless quantised target the
"noise" is the 12-bit rounding (uniform, sd 16 / 4095 / sqrt 12 ~ 0.0011), and with model
error (a soft image against a hard target) the errors are a lower bound.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from diffgz.scene import as_array

RANK_RTOL = 1e-6  # float32 Jacobians: singular values below this, relative, are null
NULL_WEIGHT = 0.1  # a component takes part in a null direction above this weight
INSENSITIVE_RTOL = 1e-4  # |J_j| max(|q_j|, 1e-3) below this, relative to the largest: barely seen


def value_and_jacobian(f, x):
    """(f(x), J) for f from vectors x (n,) to arrays (...): J (..., n) by one batch of jvps
    over the basis, whose primal is computed once. Against ``jax.jacfwd`` beside a second
    call of f, the soft pose residual's (96 px, 13 parameters) compiled in 19% less CPU
    time and ran 10% faster."""
    basis = jnp.eye(x.shape[0], dtype=x.dtype)
    return jax.vmap(lambda t: jax.jvp(f, (x,), (t,)), out_axes=(None, -1))(basis)


def jacobian_program(problem):
    """The problem's compiled (q, data) -> [J (m, n), r (m,)] in its dtype, one program per
    problem (``Problem.compiled``): the least-squares solvers' steps (``solvers.solve``),
    the standard errors, the schedule's scales and the polish's directions all read it."""
    dtype = problem.data.targets[0].dtype

    def both(q, data):
        r, J = value_and_jacobian(lambda x: problem.residual(x, data), q)
        return J, r

    return problem.compiled("fit-jacobian", both, as_array(problem.q0, dtype), problem.data)


def jacobian(problem, q) -> tuple[np.ndarray, np.ndarray]:
    """(J (m x n), r (m,)) at q, in float64 numpy."""
    J, r = jacobian_program(problem)(as_array(q, problem.data.targets[0].dtype), problem.data)
    return np.asarray(J, np.float64), np.asarray(r, np.float64)


def analyse(problem, q, at_q=None) -> tuple[dict, np.ndarray, np.ndarray]:
    """(identifiability report, standard errors of q (NaN where none), meaningful mask).
    at_q: (J, r) at q where the caller has them (``solve``: from the solver's state), else
    ``jacobian``'s."""
    spec = problem.spec
    names = spec.components
    J, r = jacobian(problem, q) if at_q is None else at_q
    m = problem.n_residuals
    n = J.shape[1]
    bad = ~np.all(np.isfinite(J), axis=1) | ~np.isfinite(r)
    if bad.any():  # no standard errors from these (an SVD of them fails): say why
        return _non_finite(spec, m, int(bad.sum())), np.full(n, np.nan), np.zeros(n, bool)
    scale = np.linalg.norm(J, axis=0)
    dead = scale == 0
    scaled = J / np.where(dead, 1, scale)
    _, s, Vt = np.linalg.svd(scaled, full_matrices=False)
    tol = RANK_RTOL * (s[0] if s.size and s[0] > 0 else 1)
    keep = s > tol
    rank = int(np.sum(keep))
    null = []
    involved = np.zeros(n, bool) | dead
    for i in np.flatnonzero(~keep):
        v = Vt[i]
        v = v / np.max(np.abs(v)) if np.max(np.abs(v)) > 0 else v
        parts = {names[j]: round(float(v[j]), 4) for j in np.flatnonzero(np.abs(v) > NULL_WEIGHT)}
        involved |= np.abs(v) > NULL_WEIGHT
        null.append({"singular_value": float(s[i]), "direction": parts})
    for j in np.flatnonzero(dead):
        null.append(
            {
                "singular_value": 0.0,
                "direction": {names[j]: 1.0},
                "why": "the image does not depend on it",
            }
        )
    dof = m - n
    s2 = float(r @ r) / dof if dof > 0 else float("nan")
    # Covariance on the identifiable subspace: D^-1 V_k diag(1 / s_k^2) V_k^T D^-1.
    Vk = Vt[keep].T / s[keep]
    cov = s2 * (Vk @ Vk.T) / np.outer(np.where(dead, 1, scale), np.where(dead, 1, scale))
    stderr = np.sqrt(np.maximum(np.diag(cov), 0))
    edge = at_edge(spec, np.asarray(q, float))
    # Sensitivity: the image change for a relative change of each component (units apart).
    sensitivity = scale * np.maximum(np.abs(np.asarray(q, float)), 1e-3)
    insensitive = sensitivity < INSENSITIVE_RTOL * (sensitivity.max() if sensitivity.size else 0)
    meaningful = ~involved & ~edge & ~insensitive & (dof > 0)
    stderr = np.where(involved | (dof <= 0), np.nan, stderr)
    report = _report(
        spec,
        m,
        rank=rank,
        identifiable=rank == n and not dead.any(),
        condition=float(s[0] / s[-1]) if s.size and s[-1] > 0 else float("inf"),
        singular_values=[float(x) for x in s],
        null_directions=null,
        residual_sd=float(np.sqrt(s2)) if dof > 0 else None,
        at_edge=[names[j] for j in np.flatnonzero(edge)],
        insensitive=[names[j] for j in np.flatnonzero(insensitive & ~dead)],
    )
    return report, stderr, meaningful


def _report(
    spec,
    m: int,
    *,
    rank,
    identifiable,
    condition,
    singular_values,
    null_directions,
    residual_sd,
    at_edge,
    insensitive,
    **more,
) -> dict:
    """The identifiability report of ``analyse``: every report's keys in one place (what
    each finding says is the caller's; ``more``: keys only some reports have)."""
    return {
        "n_params": len(spec.components),
        "n_residuals": m,
        "rank": rank,
        "identifiable": identifiable,
        "condition": condition,
        "singular_values": singular_values,
        "null_directions": null_directions,
        "residual_sd": residual_sd,
        "gauge": list(spec.notes),
        "held": list(spec.held),
        "at_edge": at_edge,
        "insensitive": insensitive,
        **more,
        "scaling": "columns of J scaled to unit length",
    }


def _non_finite(spec, m: int, count: int) -> dict:
    """``analyse``'s report where the Jacobian or the residual has NaN or Inf entries (a
    renderer bug: it promises finite derivatives for finite scenes)."""
    return _report(
        spec,
        m,
        rank=0,
        identifiable=False,
        condition=float("inf"),
        singular_values=[],
        null_directions=[],
        residual_sd=None,
        at_edge=[],
        insensitive=[],
        non_finite=count,
        why=f"the Jacobian or the residual has NaN or Inf entries in {count} of {m} "
        "residuals: no standard errors (please report this scene)",
    )


def at_edge(spec, q) -> np.ndarray:
    """Per component of q: at the edge of its range (``Bijector.at_edge``: a coefficient
    within 1e-4 of 0 or 1, a colour below 1e-4)."""
    out, i = [], 0
    for f in spec.fields:
        part = q[i : i + f.size]
        edge = f.type.bijector.at_edge
        out += list(edge(part)) if edge is not None else [False] * f.size
        i += f.size
    return np.asarray(out, bool)
