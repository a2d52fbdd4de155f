"""Solvers behind one interface, stepped one compiled iteration at a time.

    lm      optimistix.LevenbergMarquardt   (default; trust region on J^T J + lambda I)
    gn      optimistix.GaussNewton          (Hess^-1 grad ~ (J^T J)^-1 J^T r)
    dogleg  optimistix.Dogleg
    bfgs    optimistix.BFGS on 0.5 |r|^2
    adam    optax.adam through optimistix.OptaxMinimiser on 0.5 |r|^2 (the first-order
            baseline peers use; optax is an optional extra)

All work in the unconstrained u (``params``) and minimise 0.5 |r|^2. Stepping by hand
(``solver.init`` / ``step`` / ``terminate``, as ``optimistix`` does inside its loop) lets
every iteration be timed, recorded and shown; a non-finite loss stops the fit at the last
finite iterate, with a message, never returning NaN parameters.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from diffgz.scene import as_array

from .errors import FitArgumentError, FitError
from . import bijectors
from .params import q_to_p
from .uncertainty import analyse, at_edge, jacobian_program

SOLVERS = ("lm", "gn", "dogleg", "bfgs", "adam")
LEAST_SQUARES = ("lm", "gn", "dogleg")
DEFAULT_STEPS = {"lm": 100, "gn": 100, "dogleg": 100, "bfgs": 500, "adam": 3000}


def given_jacobian(dq_du):
    """The least-squares solvers' residual in u, from r and J computed apart: ``f(u, (data,
    scale, (r, J_q, u_at)))`` returns r, and its forward-mode derivative is J_u du, with
    J_u = J_q dq/du / scale the chain rule through the elementwise bijectors (``dq_du``).

    optimistix's LM, Gauss-Newton and Dogleg evaluate their residual at one point a step,
    the trial point ``y_eval`` that the step before left in their state (``jax.linearize``
    there). ``solve`` computes r and J in q at that point with the problem's Jacobian
    program (``uncertainty.jacobian_program``), which is then compiled once per problem
    and shared by the three solvers, the schedule and the polish, and each solver's step
    compiles only its linear algebra. Evaluated anywhere but at u_at, the point r and J
    belong to, f is NaN, so that a solver that evaluated its residual elsewhere would stop
    the fit at a non-finite loss (``solve``'s message) instead of taking another point's
    values (a run-time error would put a host callback in the step, which JAX's persistent
    cache cannot keep).
    Only forward mode is defined beyond the first derivative, J_u du."""

    @functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
    def f(u, args):
        _, _, (r, _, u_at) = args
        return jnp.where(jnp.all(u == u_at), r, jnp.nan)  # (see above)

    @f.defjvp
    def f_jvp(args, primals, tangents):
        (u,), (du,) = primals, tangents
        _, scale, (_, J_q, _) = args
        J_u = J_q * (dq_du(u / scale) / scale)
        return f(u, args), J_u @ du

    return f


def make_solver(name: str, rtol: float, atol: float, learning_rate: float):
    if name == "lm":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    if name == "gn":
        return optx.GaussNewton(rtol=rtol, atol=atol)
    if name == "dogleg":
        return optx.Dogleg(rtol=rtol, atol=atol)
    if name == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    if name == "adam":
        try:
            import optax
        except ImportError:
            raise FitError("--solver adam needs optax: pip install 'diffgz[adam]'") from None
        return optx.OptaxMinimiser(optax.adam(learning_rate), rtol=rtol, atol=atol)
    raise FitArgumentError(f"unknown solver {name!r}: expected one of {', '.join(SOLVERS)}")


@dataclasses.dataclass
class FitResult:
    """A finished fit. q: the statistical coordinates (``params``); params and stderr
    nested as the scene file; history: one entry per iteration."""

    problem: object
    solver: str
    q: np.ndarray
    params: dict
    stderr: dict
    meaningful: dict
    loss: float
    rmse: float
    iterations: int
    converged: bool
    message: str
    compile_s: float
    wall_s: float
    identifiability: dict
    history: list
    q_stderr: np.ndarray = None  # standard errors of q (NaN where there is none)
    q_meaningful: np.ndarray = None  # whether each is meaningful (``uncertainty``)
    analysis_s: float = 0.0  # after the iterations: standard errors, identifiability, checks
    stages: list | None = None  # a sigma schedule's stages (``schedule.solve_schedule``)
    bias: dict | None = None  # and its model bias against the targets' noise
    corrections: list | None = None  # its bias-correction rounds (``schedule.corrected``)
    polish: dict | None = None  # and the pattern search on the hard rmse after them

    def table(self) -> str:
        """The fitted components: value, standard error, whether it is meaningful."""
        names = self.problem.spec.components
        se, ok = self.q_stderr, self.q_meaningful
        lines = [f"{'parameter':<16} {'value':>12} {'std error':>12}  meaningful"]
        for name, v, e, m in zip(names, self.q, se, ok):
            err = "-" if not math.isfinite(e) else f"{e:.3g}"
            lines.append(f"{name:<16} {v:>12.6g} {err:>12}  {'yes' if m else 'no'}")
        return "\n".join(lines)

    def to_json(self) -> dict:
        return {
            "params": self.params,
            "stderr": self.stderr,
            "meaningful": self.meaningful,
            "loss": self.loss,
            "rmse": self.rmse,
            "iterations": self.iterations,
            "converged": self.converged,
            "message": self.message,
            "solver": self.solver,
            "mode": self.problem.mode,
            "dtype": str(self.problem.data.targets[0].dtype),
            "targets": [
                {"source": s, "encoding": e}
                for s, e in zip(self.problem.sources, self.problem.encodings)
            ],
            "compile_s": self.compile_s,
            "wall_s": self.wall_s,
            "analysis_s": self.analysis_s,
            "identifiability": self.identifiability,
            "history": self.history,
            **(
                {"stages": self.stages, "corrections": self.corrections, "polish": self.polish}
                if self.stages is not None
                else {}
            ),
            **({"bias": self.bias} if self.bias is not None else {}),
        }


_RESULT = jax.tree_util.tree_structure(optx.RESULTS.successful)  # a result code's tree


def _is_array_or_shape(x) -> bool:
    return eqx.is_array(x) or isinstance(x, jax.ShapeDtypeStruct)


def _arrays(state) -> list:
    """The arrays of a solver state (its other parts, traced functions, are left out)."""
    return jax.tree_util.tree_leaves(eqx.filter(state, eqx.is_array))


def _loss_from_state(state):
    """0.5 |r|^2 at the accepted iterate, where the solver's state holds it."""
    info = getattr(state, "f_info", None)
    if info is not None and hasattr(info, "residual"):
        return 0.5 * jnp.sum(info.residual**2)
    if info is not None and hasattr(info, "f"):
        return info.f
    return None


def solve(
    problem,
    solver: str = "lm",
    *,
    max_steps: int | None = None,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    learning_rate: float = 0.02,
    progress=None,
    truth: np.ndarray | None = None,
    uncertainty: bool = True,
    scale: np.ndarray | None = None,
) -> FitResult:
    """Fit ``problem`` (``problem.build_problem``) from its q0.

    progress: None (quiet), True (print to stderr) or a callable(entry dict).
    truth: the true q, to record the relative parameter error in the history (reports).
    Times, which add up to the call's: compile_s from the call to the first iteration
    (tracing, or reading back, and compiling init and the step, and the first loss); wall_s the
    iterations; analysis_s what follows them (standard errors, identifiability, the checks
    behind "converged"). LM, Gauss-Newton and Dogleg take r and J at each step's trial
    point from the problem's Jacobian program (``given_jacobian``), and their standard
    errors use the Jacobian their state holds at the last accepted step.
    History entries: iter, time_s (since the first iteration), loss, rmse, params (named
    and nested as ``FitResult.params``), q (the solver's coordinates, ``params`` module).
    scale: the solver steps in u * scale (default 1: u itself), so that a damped step (LM's
    J^T J + lambda I) treats components of unlike sensitivity alike (``jacobian_scale``).
    """
    t0 = time.perf_counter()
    if solver not in SOLVERS:
        raise FitArgumentError(f"unknown solver {solver!r}: expected one of {', '.join(SOLVERS)}")
    max_steps = DEFAULT_STEPS[solver] if max_steps is None else max_steps
    optimiser = make_solver(solver, rtol, atol, learning_rate)
    spec, data = problem.spec, problem.data
    dtype = data.targets[0].dtype

    def residual_u(us, args):  # us = u * scale; args = (data, scale) (and r and J given)
        d, s = args[:2]
        return problem.residual(spec.q_of_u(us / s), d)

    def loss_of(u, d):
        r = residual_u(u, d)
        return 0.5 * jnp.sum(r * r)

    least_squares = solver in LEAST_SQUARES
    given_residual = given_jacobian(spec.dq_du)

    def fn(u, d):  # least squares: the residual (r, J given in d); minimisers: 0.5 |r|^2
        if least_squares:
            return given_residual(u, d), None
        return loss_of(u, d), None

    tags = frozenset()
    scale = np.ones(spec.size) if scale is None else np.asarray(scale, float)
    u0 = as_array(spec.u_of_q(problem.q0) * scale, dtype)
    data = (data, as_array(scale, dtype))
    if least_squares:
        # r and J at the solver's next trial point, from the problem's Jacobian program
        # (``given_jacobian``): the steps' programs hold no renderer.
        jacobian_at = jacobian_program(problem)

        def given_at(u_eval):
            J, r = jacobian_at(spec.q_of_scaled_u(u_eval, data[1]), problem.data)
            return r, J, u_eval

        m = sum(int(np.size(t)) for t in problem.data.targets)  # the residual's length
        given0 = (jnp.zeros(m, dtype), jnp.zeros((m, spec.size), dtype), u0)
        data = (*data, given0)

    def with_given(d, given):  # the step's data, with r and J at its trial point
        return (*d[:2], given) if least_squares else d

    def init(u, d):
        f_struct, aux_struct = jax.eval_shape(fn, u, d)
        return optimiser.init(fn, u, d, {}, f_struct, aux_struct, tags)

    # Every solver but Adam accepts its first step by construction: it evaluates the
    # residual at u0 and stays there (optimistix's searches accept on first_step). That step
    # gives the first loss, so init computes none: no program of the residual but the step.
    evaluates_first = solver != "adam"

    def init_arrays(u, d):  # the state's arrays (and Adam's first loss: one program)
        return _arrays(init(u, d)), [] if evaluates_first else [loss_of(u, d)]

    def state_of(u, arrays, d):
        # The state's arrays into the state: its other parts (the solver's traced
        # functions) come from tracing init, as they do for the state init returns.
        shapes, others = eqx.partition(eqx.filter_eval_shape(init, u, d), _is_array_or_shape)
        tree = jax.tree_util.tree_structure(shapes)
        return eqx.combine(jax.tree_util.tree_unflatten(tree, arrays), others)

    def step_arrays(u, arrays, d, given):
        d = with_given(d, given)
        state = state_of(u, arrays, d)
        u, state, _ = optimiser.step(fn, u, d, {}, state, tags)
        done, result = optimiser.terminate(fn, u, d, {}, state, tags)
        loss = _loss_from_state(state)
        if loss is None or solver == "adam":  # Adam's state holds the loss before its update
            loss = loss_of(u, d)
        # (Least squares: the next trial point, where the next step evaluates the residual.)
        u_eval = state.y_eval if least_squares else u
        return u, _arrays(state), done, result, loss, spec.q_of_u(u / d[1]), u_eval

    def linearised(u, arrays, d):
        # A least-squares state holds the residual and its linearisation (jax.linearize) at
        # the accepted u: J in u from the linear part alone (J_u du, ``given_jacobian``),
        # and dq/du, without computing the residual again.
        info = state_of(u, arrays, d).f_info
        return info.jac.as_matrix(), info.residual, spec.dq_du(u / d[1])

    # Compiled programs of flat arrays, traced once per problem shape (``diffgz.programs``:
    # a second run of the same fit reads them back instead of tracing the renderer again).
    kept = functools.partial(problem.compiled, key=(solver, repr((rtol, atol, learning_rate))))
    state = kept("fit-init", init_arrays, u0, data)(u0, data)
    if not evaluates_first:
        *state, loss0 = state
    given = data[2] if least_squares else ()
    step_c = kept("fit-step", step_arrays, u0, state, data, given)
    n_state = len(state)

    def stepped(u, state, u_eval):  # u, state, done, code, loss, q, the next u_eval
        out = step_c(u, state, data, given_at(u_eval) if least_squares else ())
        return out[0], out[1 : 1 + n_state], *out[1 + n_state :]

    state_at_u = None  # the solver's state at u, once a step has been taken
    u_eval = u0  # where the next step evaluates the residual (least squares)
    if evaluates_first:  # (u stays u0; the state now holds the residual there)
        _, state, _, _, loss0, _, u_eval = stepped(u0, state, u_eval)
        state_at_u = state if math.isfinite(float(loss0)) else None
    report, finish = _progress(progress, max_steps)
    n_res = problem.n_residuals
    u = u0
    loss0 = float(loss0)
    entry = functools.partial(_entry, n_res=n_res, truth=truth, named=_namer(problem))
    history = [entry(0, 0.0, loss0, q=problem.q0)]
    compile_s = time.perf_counter() - t0
    report(history[-1])
    message, converged = (
        f"stopped after max_steps = {max_steps} steps without meeting rtol/atol",
        False,
    )
    t_start = time.perf_counter()
    it = 0
    q_at_u = None  # q of the last accepted step's u, as its program computed it
    try:
        for it in range(1, max_steps + 1):
            u_new, state, done, code, loss, q, u_eval = stepped(u, state, u_eval)
            loss = float(loss)
            elapsed = time.perf_counter() - t_start
            if not math.isfinite(loss) or not np.all(np.isfinite(np.asarray(u_new))):
                message = (
                    f"stopped at iteration {it}: the loss became non-finite; "
                    "returning the last finite iterate"
                )
                it -= 1
                break
            u, q_at_u, state_at_u = u_new, np.asarray(q, float), state
            history.append(entry(it, elapsed, loss, q=q_at_u))
            report(history[-1])
            if solver in LEAST_SQUARES and _stalled(history, rtol):
                converged = True
                message = (
                    f"converged (loss unchanged to {STALL_RTOL:g} relative over "
                    f"{STALL_STEPS} iterations)"
                )
                break
            if bool(done):
                result = jax.tree_util.tree_unflatten(_RESULT, [code])
                converged = bool(result == optx.RESULTS.successful)
                message = (
                    "converged (rtol/atol met)" if converged else f"stopped: {optx.RESULTS[result]}"
                )
                break
    except KeyboardInterrupt:  # keep the work done so far
        it = len(history) - 1
        message = f"interrupted after iteration {it}; returning the last iterate"
    t_end = time.perf_counter()
    finish(history[-1])
    wall_s = t_end - t_start
    # (No step taken: q of u0, in which an init on a bound has moved just inside it.)
    if q_at_u is None:
        q_at_u = np.asarray(spec.q_of_u(as_array(spec.u_of_q(problem.q0), dtype)), float)
    q = q_at_u
    loss = history[-1]["loss"]  # at u: the last recorded iterate
    if uncertainty:
        at_u = None
        if solver in LEAST_SQUARES and state_at_u is not None:
            at_u = kept("fit-linearised", linearised, u, state_at_u, data)(u, state_at_u, data)
        ident, se, meaningful = analyse(problem, q, _jacobian_in_q(at_u, scale))
    else:
        ident, se, meaningful = {}, np.full(q.shape, np.nan), np.zeros(q.shape, bool)
    corner = _degenerate_corner(spec, q, ident)
    if corner:
        converged, message = False, corner
    elif "non_finite" in ident:  # the steps used the same derivatives
        converged, message = False, f"not converged: {ident['why']}"
    elif converged:  # a stop where no step helps is not yet an answer
        wrong = _above_noise(problem, history[-1]["rmse"])
        if at_edge(spec, q).any():  # only then is the gradient needed (one more compile)
            # In q, not u: at a saturated sigmoid the gradient in u is 0 in floating point.
            g_q = jax.grad(lambda q_, d: 0.5 * jnp.sum(problem.residual(q_, d) ** 2))(
                jnp.asarray(q, dtype), problem.data
            )
            wrong = _pushing_out(spec, q, np.asarray(g_q, float)) or wrong
        if wrong:
            converged, message = False, wrong
    result = FitResult(
        problem=problem,
        solver=solver,
        q=q,
        params={},
        stderr={},
        meaningful={},
        loss=loss,
        rmse=math.sqrt(2 * loss / max(n_res, 1)),
        iterations=it,
        converged=converged,
        message=message,
        compile_s=compile_s,
        wall_s=wall_s,
        identifiability=ident,
        history=history,
        q_stderr=se,
        q_meaningful=meaningful,
    )
    if uncertainty and problem.mode == "soft" and spec.moves_geometry():
        from .schedule import judge_plain  # (schedule imports this module)

        judge_plain(result)  # model bias against the targets' noise
    _fill_params(result, q, se, result.q_meaningful)
    result.analysis_s = time.perf_counter() - t_end
    return result


def _jacobian_in_q(at_u, scale):
    """(J = d r / d q, r) in float64 from ``linearised``'s (d r / d (u scale), r, dq/du), or
    None (``analyse`` then computes J itself) where there is none or a component's dq/du is
    too small to divide by (a saturated sigmoid: 0 in floating point)."""
    if at_u is None:
        return None
    J_us, r, dq_du = (np.asarray(x, np.float64) for x in at_u)
    if not np.all(np.isfinite(dq_du) & (np.abs(dq_du) > DQ_DU_FLOOR)):
        return None
    return J_us * scale / dq_du, r


DQ_DU_FLOOR = 1e-30  # below this, J in q is not recovered from J in u (float32: 1e-38 is denormal)
# A loss that no step lowers by more than STALL_RTOL, STALL_STEPS times, has converged.
STALL_STEPS = 8
STALL_RTOL = 1e-6  # (float32 rounding: the solver's own rtol on y may never be met there)


def _stalled(history, rtol) -> bool:
    if len(history) <= STALL_STEPS:
        return False
    best_before = min(e["loss"] for e in history[:-STALL_STEPS])
    recent = min(e["loss"] for e in history[-STALL_STEPS:])
    return recent >= best_before * (1 - max(STALL_RTOL, rtol))


def _degenerate_corner(spec, q, ident) -> str | None:
    """A stop at the edge of a range where other parameters lose their effect (Ks at 0,
    where spec changes nothing) is a local minimum, not an answer: say so."""
    edge = at_edge(spec, np.asarray(q, float))
    if not edge.any() or not ident:
        return None
    names = spec.components
    at = [names[j] for j in np.flatnonzero(edge)]
    lost = {c for d in ident["null_directions"] for c in d["direction"]} | set(ident["insensitive"])
    lost = sorted(lost - set(at))
    if not lost:
        return None
    return (
        f"stopped in a degenerate corner: {', '.join(at)} at the edge of the range, where "
        f"{', '.join(lost) or 'other parameters'} barely change the image; a local minimum, not "
        "the solution: start elsewhere"
    )


NOISE_FACTOR = 10  # an rmse this many times the target's quantisation noise is not a fit


def _pushing_out(spec, q, g) -> str | None:
    """Components at the edge of their range (g: the loss's gradient in q) whose loss still
    falls outwards (the bound holds the fit, not the data) or falls inwards (the fit is stuck
    where the range's transform is flat, though the data pull it in)."""
    edge = at_edge(spec, q)
    outwards = ((q > 0.5) & (g < 0)) | ((q < 0.5) & (g > 0))
    inwards = ((q > 0.5) & (g > 0)) | ((q < 0.5) & (g < 0))
    parts = []
    for mask, why in (
        (
            edge & outwards,
            "the loss still falls outwards: the bound holds the fit, not the data "
            "(the scene, its lights or the target do not match; try --mask foreground)",
        ),
        (
            edge & inwards,
            "the loss falls inwards, but the range's transform is flat there: the "
            "fit is stuck (start elsewhere: other --init values or --starts)",
        ),
    ):
        if mask.any():
            names = ", ".join(f"{spec.components[j]} = {q[j]:.4g}" for j in np.flatnonzero(mask))
            parts.append(f"{names} at the edge of the range; {why}")
    return "not converged: " + "; ".join(parts) if parts else None


def _above_noise(problem, rmse) -> str | None:
    """An rmse far above the quantisation noise of 8- or 16-bit targets: a local minimum or
    a model that cannot reach the target (float targets have no known noise: no test)."""
    floor = problem.noise_floor
    if not floor or rmse <= NOISE_FACTOR * floor:
        return None
    return (
        f"not converged: rmse {rmse:.3e} is {rmse / floor:.0f} times the targets' quantisation "
        f"noise ({floor:.2e}): a local minimum or a scene that cannot match the target (try other "
        "--init values or --starts, or check the scene)"
    )


def _entry(it, t, loss, *, q, n_res, truth, named):
    e = {
        "iter": it,
        "time_s": round(t, 6),
        "loss": loss,
        "rmse": math.sqrt(2 * loss / max(n_res, 1)),
    }
    if truth is not None:
        e["param_error"] = relative_error(q, truth)
    e["params"] = named(q)
    e["q"] = [float(x) for x in q]
    return e


def _namer(problem):
    """q -> the values it stands for, named and nested as ``FitResult.params``."""
    spec, scene = problem.spec, problem.data.scenes[0]
    L = scene.lights.color.shape[0]

    def named(q):
        return _nested_lists(spec.nested(_field_values(spec, np.asarray(q, float), scene), L))

    return named


def _field_values(spec, q, scene) -> dict:
    values, i = {}, 0
    for f in spec.fields:
        # On the host: only a direction's angles need JAX (q_to_p is traceable), and eager
        # JAX runs a small compiled program per operation.
        values[f.name] = np.asarray(q_to_p(f, q[i : i + f.size], scene), float)
        i += f.size
    return values


def _nested_lists(tree):
    if isinstance(tree, dict):
        return {k: _nested_lists(v) for k, v in tree.items()}
    if isinstance(tree, (list, tuple, np.ndarray)):
        return [_nested_lists(v) for v in tree]
    return float(tree)


def relative_error(q, truth) -> float:
    """max_i |q_i - t_i| / max(|t_i|, 1e-3): the worst component's relative error."""
    q, truth = np.asarray(q, float), np.asarray(truth, float)
    return float(np.max(np.abs(q - truth) / np.maximum(np.abs(truth), 1e-3)))


PROGRESS_EVERY_S = 0.5  # past the first 10 iterations, a progress line at most this often


def _progress(progress, max_steps: int):
    """``(report, finish)``: ``report(entry)`` for each iteration, and ``finish(entry)`` at
    the end, which shows the last iteration where the printed log passed over it."""

    def quiet(entry):
        return None

    if progress is None or progress is False:
        return quiet, quiet
    if callable(progress):
        return progress, quiet
    import sys

    last = {"time": 0.0, "iter": 0}

    def show(entry):
        it, t = entry["iter"], entry["time_s"]
        if it > 10 and t - last["time"] < PROGRESS_EVERY_S and it < max_steps:
            return
        skipped = it - last["iter"] - 1
        if skipped > 0:
            print(
                f"  ({skipped} iterations not shown: every one is in the result's history)",
                file=sys.stderr,
            )
        last.update(time=t, iter=it)
        extra = f"  param err {entry['param_error']:.2e}" if "param_error" in entry else ""
        left = ""
        if it > 0:  # at this pace, the most the remaining steps could take
            left = f"  (at most {max_steps - it} more steps, {t / it * (max_steps - it):.1f} s)"
        print(
            f"  iter {it:>4}  loss {entry['loss']:.6e}  rmse {entry['rmse']:.3e}"
            f"  {t:7.3f} s{extra}{left}",
            file=sys.stderr,
        )

    def finish(entry):
        if entry["iter"] > last["iter"]:
            last["time"] = -float("inf")  # shown whatever the pace
            show(entry)

    return show, finish


def _fill_params(result: FitResult, q, se, meaningful):
    spec = result.problem.spec
    L = result.problem.data.scenes[0].lights.color.shape[0]
    scene = result.problem.data.scenes[0]
    values, errors, ok = _field_values(spec, q, scene), {}, {}
    i = 0
    for f in spec.fields:
        e = se[i : i + f.size]
        if f.type.bijector in (bijectors.DIRECTION, bijectors.PLANE):  # G diag(se^2) G^T
            part = jnp.asarray(q[i : i + f.size])
            G = np.asarray(jax.jacfwd(lambda x: q_to_p(f, x, scene))(part), float)
            e = (
                np.sqrt(np.maximum((G * G) @ (e * e), 0))
                if np.all(np.isfinite(e))
                else np.full(3, np.nan)
            )
        errors[f.name] = np.where(np.isfinite(e), e, np.nan)
        ok[f.name] = bool(np.all(meaningful[i : i + f.size]))
        i += f.size
    result.params = spec.nested(values, L)
    result.stderr = _nan_to_none(spec.nested(errors, L))
    result.meaningful = spec.nested(ok, L)


def _nan_to_none(tree):
    if isinstance(tree, dict):
        return {k: _nan_to_none(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_nan_to_none(v) for v in tree]
    return None if isinstance(tree, float) and not math.isfinite(tree) else tree


def start_points(problem, n: int, seed: int = 0) -> list:
    """n starting q: the problem's own q0 first, then n - 1 drawn where each field's bijector
    says (``Bijector.starts``: spec on a log scale; camera, lookat, fov and directions keep
    q0), stratified so that each component's draws cover its range evenly."""
    rng = np.random.default_rng(seed)
    q0 = np.asarray(problem.q0, float)
    m = n - 1
    # Latin hypercube: column j puts one of the m starts in each of m strata of [0, 1).
    strata = (
        np.stack([rng.permutation(m) for _ in range(q0.size)], axis=1)
        if m
        else np.zeros((0, q0.size))
    )
    u = (strata + rng.uniform(size=strata.shape)) / max(m, 1)
    points = [q0]
    for k in range(m):
        q, i = q0.copy(), 0
        for f in problem.spec.fields:
            if f.type.bijector.starts is not None:
                lo, hi, log_scale = f.type.bijector.starts
                t = u[k, i : i + f.size]
                q[i : i + f.size] = lo * (hi / lo) ** t if log_scale else lo + t * (hi - lo)
            i += f.size
        points.append(q)
    return points


def solve_starts(
    problem, starts: int, solver: str = "lm", *, seed: int = 0, progress=None, **options
):
    """``solve`` from ``start_points(problem, starts)``; returns (the result of least loss,
    every result in start order). A converged result is preferred to a lower loss that did
    not converge only when their losses agree to 1e-6 relative."""
    results = [
        solve(dataclasses.replace(problem, q0=q), solver, progress=progress, **options)
        for q in start_points(problem, starts, seed)
    ]
    best = min(results, key=lambda r: (r.loss * (1 - 1e-6 * r.converged), not r.converged))
    return best, results
