"""Coarse to fine over the soft mode's blur, then bias correction: a pose fit that ends where
it can be trusted.

A fit that moves the camera renders soft images, whose edges are blurred over sigma pixels
and whose depth order is blended over gamma. A wide blur gives the loss a wider basin; a
narrow one is a model closer to the hard target. ``solve_schedule`` fits at the first sigma,
then at each next one (gamma scaled alike), each stage starting from the last; the
automatic schedule steps sigma down by sqrt 2 from SCHEDULE_START:

    stage k:  sigma_k = SCHEDULE_START / 2^(k/2),  gamma_k = sigma_k * problem.gamma / problem.sigma

It stops after the first stage whose model bias is below the targets' quantisation noise,
or at ``SCHEDULE_FLOOR`` pixels. The model bias at q is what the soft model adds to the
hard image the course draws, over the pixels that count:

    bias(q) = rms_mask(render_soft(q; sigma, gamma) - render_hard(q))

Where the last stage's bias is still above the noise, bias-correction rounds follow at
CORRECT_BLUR times its sigma (``corrected``, deferred correction): each fits the soft model
to the target plus the bias at the round's start, so that a fixed point solves
J_soft^T (hard(q) - target) = 0.
The soft model then gives only the derivatives, and the answer is the hard model's: the
result's rmse is the hard one, judged against what the noise and the background's own
bin residual leave (``hard_fit``).

After the rounds, ``polish_hard`` searches the hard rmse itself, from the rounds' answer:
a pattern search along the soft Jacobian's singular directions, each scaled to change the
soft residual by a step h, with h halved after a sweep that found no lower hard rmse, down to
a quarter of a standard error. The hard image has no derivative in the camera, but its rmse
over many edge pixels is a staircase of steps far finer than the soft model's bias: on the
teapot at 96 px (BFGS) the rounds ended 0.0128 from the true camera at 1.55 times the hard
rmse that noise and background leave; 805 hard renders took it to 0.0009 and 1.000 times.
Where a search moved, it restarts with directions recomputed where it stopped (a valley
that bends: at 256 px, 0.0055 off to 0.0013 off the camera). A polished result is converged
where the search reached its finest step and its hard rmse is within ``hard_tolerance`` of
what noise and background leave; its standard errors are meaningful where the soft Jacobian
at half the last sigma gives them within BLUR_SE_FACTOR (the error bars do not hang on the
blur) and where polishes from KICK_SE of them away end within BIAS_SIGMAS of the answer
(``polish_spread``: on a staircase the search's resolution can be coarser than the noise;
at 256 px it is for the pose, and those standard errors are then marked not meaningful).

The result reports every stage and round and, unpolished, compares the last two: where a
component moved between them by more than 3 of its standard errors, the standard error is marked not
meaningful (model bias dominates it, not the targets' noise). The same is said where an
uncorrected last stage's bias is above the noise, and no standard error is meaningful where
the rmse is far above what noise and bias explain (not an optimum: ``short_of_optimum``,
``short_of_hard_optimum``). Only the end pays for the standard errors. Every stage and
round runs the same compiled programs (sigma, gamma and the targets are traced inputs of
``Problem.data``).

Why these choices (the teapot, 128 px, against its own hard 8-bit render, from a camera 0.4
off, a lookat 0.2 off and a fov 2 degrees off; ``issues`` 11):
- The stages need K of 8 or more. At K = 4, candidates past the K fade out wherever a pixel
  has more (half the pixels of the 48-pixel torus), and the loss ripples: its gradient in
  the fov changes sign within 1/8 degree. K = 4 fits ended 0.5 to 0.7 off, K = 8 fits 0.1.
- Wide first stages hurt against a hard target: at 4 pixels the soft image is 9e-2 rms
  from the hard one (80 times the noise), and 4 and 2 pixel stages (at K = 4; not tried at
  K = 8) moved the camera to 1.7 off. SCHEDULE_START is 0.5 pixels.
- gamma goes down with sigma (0.02 sigma): a gamma of 0.002 sigma from the start ended in a
  local minimum 1.9 off.
- What is left is the camera's distance against its fov (the image barely changes when
  both move together): the soft model's bias moves the fit along that line. At 256 px
  against the course's own image (K = 8), halving sigma from 0.5 to 1/16 px left the camera
  0.033 off, each stage ending where LM's steps no longer lowered the loss (rmse 5.8e-3;
  the truth's, at 1/32 px, 3.0e-3). Steps of sqrt 2 down to 1/16 px left it 0.014 off,
  down to 1/32 px 0.0070 off (rmse 3.7e-3, 1.6 times what noise and bias explain: still
  short). Bias correction from there at the same 1/32 px moved nothing (a round lowered the
  hard rmse by 0.2%): its Jacobian sees too few pixels. At 1/16 px (CORRECT_BLUR = 2) the
  rounds lowered it from 4.18e-3 to 3.59e-3, 2.87e-3, 2.71e-3 and 2.61e-3 (the truth's:
  1.79e-3), and a fifth raised it to 2.70e-3; the camera ended 0.0031 off, the fov 0.0072
  degrees, Kd within 2e-5, Ks within 2e-4 and spec 31.996 (``--schedule auto``, end to end).
  At 1.46 times the hard rmse that noise and background leave, that is not yet the optimum
  (``hard_tolerance``): not converged. A continuation that stopped at 1.48 times it had the
  fov 9 of its standard errors off. Correction from the 1/8 px stage instead
  (0.042 off) stalled near 0.017: it is the last step, not a replacement for fine stages.

Each stage steps in u scaled by the Jacobian's column norms at its start
(``jacobian_scale``): a fov in degrees, a camera position in scene units and a log
specular exponent move the image at rates that differ by orders of magnitude, and LM's
isotropic damping (J^T J + lambda I) would otherwise crawl along the slow ones.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import numpy as np

from diffgz.images import background_color

from .errors import FitArgumentError
from .solvers import FitResult, _degenerate_corner, _entry, _fill_params, _namer, solve
from .uncertainty import analyse, jacobian

SCHEDULE_START = 0.5  # pixels: the first stage's blur
SCHEDULE_FLOOR = 1.0 / 32  # pixels: the narrowest stage
SCHEDULE_STEP = 0.5  # halvings of sigma from one stage to the next (sqrt 2)
STAGE_STEPS = 60  # the most steps of a stage before the last
BIAS_SIGMAS = 3.0  # a shift between the last two stages above this many standard errors
# An rmse above this many times sqrt(noise^2 + bias^2) has stopped short of the soft model's
# optimum. At the course's teapot (256 px, sigma 1/32 px) the truth's rmse is 1.12 times that
# (the rest: the background's 8-bit bin), and a fit stalled 0.03 from it, 1.85 times.
SHORT_FACTOR = 1.5
CORRECT_ROUNDS = 6  # the most bias-correction rounds after the last stage (``corrected``)
CORRECT_STEPS = 25  # the most steps of a round
CORRECT_BLUR = 2.0  # the rounds' sigma over the last stage's (their Jacobian's blur)
CORRECT_GAIN = 0.02  # a round that lowers the hard rmse by less than this is a fixed point
# The polish after the rounds (``polish_hard``): a pattern search on the hard rmse whose
# steps change the soft residual's norm by POLISH_START at first, halving to POLISH_FLOOR.
POLISH_START = 0.2
POLISH_FLOOR = 0.25  # times the hard rmse: about a quarter of a standard error along each
POLISH_EVALS = 5000  # the most hard renders of a polish
# The most times the polish recomputes its directions at where it stopped and starts again
# from POLISH_START: on the teapot at 256 px, the first search stopped 0.0055 off the
# camera at 1.09 times the optimum's hard rmse; two restarts took it to 0.0013 and 1.000.
POLISH_RESTARTS = 8
# After the polish, a standard error is meaningful where the one from the soft Jacobian at
# half the sigma is within this factor of it (the error bar does not depend on the blur).
BLUR_SE_FACTOR = 1.5
# ... and where polishes from POLISH_CHECKS starts, each component KICK_SE of its standard
# errors away (random signs), end within BIAS_SIGMAS of them from the answer: the hard
# rmse is a staircase, and on the teapot at 256 px the polish's answer was 7 to 11
# standard errors off the truth in the camera and fov (its soft-Jacobian standard errors,
# 8e-5 to 1.2e-4 on the camera, agreed within 1.16 times at half the sigma).
POLISH_CHECKS = 2
KICK_SE = 4.0
# A bias-corrected fit whose hard rmse is above 1 + max(SHORT_HARD_SLACK, 2 / sqrt(m)) times
# what the noise and the background leave (``hard_fit``; m residuals that count) is not at
# the optimum. That figure is sharp: the truth's hard rmse is 1.0000 to 1.0022 times it (the
# torus at 24 and 48 px, the teapot at 96, 128 and 256 px), where the rounding's own
# scatter is about 0.45 / sqrt(m) relative; 2 / sqrt(m) is 4.5 of those. A teapot fit
# 0.0055 off at 256 px was 1.093 times it, with standard errors 40 times smaller than its
# error (1.2 had called it converged); one 0.003 off, 1.48 times.
SHORT_HARD_SLACK = 0.01


def hard_tolerance(m: int) -> float:
    """The factor over the expected hard rmse up to which a fit of m residuals is at the
    hard model's optimum (``SHORT_HARD_SLACK``)."""
    return 1 + max(SHORT_HARD_SLACK, 2 / math.sqrt(max(m, 1)))


def sigmas(start: float = SCHEDULE_START, floor: float = SCHEDULE_FLOOR) -> list[float]:
    """The automatic schedule: start / 2^(k SCHEDULE_STEP), k = 0, 1, ... down to floor
    (inclusive)."""
    if not (0 < floor <= start) or not math.isfinite(start):
        raise FitArgumentError(
            f"a schedule from sigma {start:g} to {floor:g}: expected 0 < floor <= start"
        )
    count = int(math.floor(math.log2(start / floor) / SCHEDULE_STEP + 1e-9))
    return [float(start) / 2 ** (k * SCHEDULE_STEP) for k in range(count + 1)]


def parse_schedule(text: str) -> list[float] | None:
    """--schedule: "auto" (``sigmas()``), "none" or a list of decreasing sigmas "4,2,1"."""
    if text in (None, "", "none"):
        return None
    if text == "auto":
        return sigmas()
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise FitArgumentError(
            f"--schedule {text}: expected auto, none or sigmas such as 4,2,1,0.5"
        ) from None
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise FitArgumentError(f"--schedule {text}: sigmas must be positive numbers")
    if any(b >= a for a, b in zip(values, values[1:])):
        raise FitArgumentError(f"--schedule {text}: sigmas must decrease")
    return values


def _renders(problem, q) -> list:
    """Per view: its soft and hard float images at q (float64), its target and its mask."""
    views = enumerate(zip(problem.data.targets, problem.data.masks))
    return [
        (
            np.asarray(problem.render(q, view), np.float64),
            np.asarray(problem.render(q, view, mode="hard"), np.float64),
            np.asarray(target, np.float64),
            np.asarray(mask, np.float64),
        )
        for view, (target, mask) in views
    ]


def model_bias(problem, q) -> float:
    """rms over the pixels that count of the soft render at q minus the hard one (float64)."""
    total, count = 0.0, 0.0
    for soft, hard, _, m in _renders(problem, q):
        total += float(np.sum(m * (soft - hard) ** 2))
        count += float(np.sum(m)) * soft.shape[-1]
    return math.sqrt(total / max(count, 1.0))


def corrected(problem, q, renders=None):
    """The problem whose targets carry the soft model's bias at q (deferred correction):

        target' = target + mask (soft(q) - hard(q))

    Its residual at q is the hard residual, hard(q) - target, and at a fixed point q* of
    fitting the soft model to target' (then q moves no more) the soft Jacobian's normal
    equations hold for that hard residual: J_soft^T (hard(q*) - target) = 0. The soft model
    gives the derivatives; its bias no longer moves the answer. Same shapes, same programs.
    renders: ``_renders(problem, q)`` where the caller has them already."""
    renders = _renders(problem, q) if renders is None else renders
    targets = tuple(
        problem.data.targets[v] + (m * (soft - hard)).astype(t.dtype)
        for v, (soft, hard, t, m) in enumerate(renders)
    )
    data = dataclasses.replace(problem.data, targets=targets)
    return dataclasses.replace(problem, data=data, q0=np.asarray(q, float))


def hard_fit(problem, q, noise: float | None, renders=None) -> tuple[float, float | None]:
    """(rms over the pixels that count of hard(q) - target, and what it is expected to be at
    the hard model's optimum), float64; the second is None where the noise is unknown.

    Expected: the targets' noise where the hard render draws a triangle; where it draws
    none (its colour is the background's), the background's own residual, which no value
    changes (the course's background sits on a bin edge: -8/4095 read at the bin centre),
    up to half a quantisation bin (a bin is sqrt(12) noise wide): a larger one is a
    silhouette out of place, not the target's rounding. renders: as for ``corrected``."""
    renders = _renders(problem, q) if renders is None else renders
    total = expected = count = 0.0
    half_bin = None if noise is None else noise * 12**0.5 / 2
    for view, (_, hard, target, m) in enumerate(renders):
        background = np.asarray(background_color(problem.data.scenes[view].background), float)
        empty = np.all(np.abs(hard - background) < 1e-6, axis=-1, keepdims=True)
        squared = m * (hard - target) ** 2
        total += float(np.sum(squared))
        if half_bin is not None:
            bin_rounding = np.minimum(squared, m * half_bin**2)
            expected += float(np.sum(np.where(empty, bin_rounding, m * noise**2)))
        count += float(np.sum(m)) * hard.shape[-1]
    count = max(count, 1.0)
    return math.sqrt(total / count), (None if noise is None else math.sqrt(expected / count))


def hard_rmse(problem, q) -> float:
    """rms over the pixels that count of hard(q) - target, float64: one hard render a view."""
    return hard_rmse_of(problem)(q)


def hard_rmse_of(problem):
    """``hard_rmse`` as a function of q alone, with the targets and masks read into float64
    once: a polish evaluates it thousands of times."""
    views = [
        (np.asarray(target, np.float64), np.asarray(mask, np.float64))
        for target, mask in zip(problem.data.targets, problem.data.masks)
    ]
    count = max(sum(float(np.sum(m)) * target.shape[-1] for target, m in views), 1.0)

    def at(q) -> float:
        total = 0.0
        for view, (target, m) in enumerate(views):
            hard = np.asarray(problem.render(q, view, mode="hard"), np.float64)
            total += float(np.sum(m * (hard - target) ** 2))
        return math.sqrt(total / count)

    return at


def polish_hard(
    problem,
    q,
    start=POLISH_START,
    floor=POLISH_FLOOR,
    evals=POLISH_EVALS,
    restarts=POLISH_RESTARTS,
) -> dict:
    """A pattern search on the hard rmse from q: the end of a pose fit.

    The hard image is piecewise constant in the camera, so it has no derivative to follow,
    but its rmse over many edge pixels is a fine staircase whose steps are far smaller than
    the soft model's bias. The search steps along the soft Jacobian's singular directions,
    scaled by their singular values in the fit's unconstrained coordinates (u, so that no
    step leaves a range): a step of size h along v_k / s_k changes the soft residual by
    about h in norm, whatever its units, and the valleys the soft model sees (the camera's
    distance against the fov) are searched along, not across. A sweep tries each direction
    both ways and takes each step that lowers the hard rmse; after a sweep with none it
    halves h, from ``start`` down to ``floor`` times the hard rmse (a standard error moves
    the residual by about the rmse: the search ends within a fraction of one). Where a
    search moved, the directions are recomputed where it stopped and it starts again from
    ``start``, up to ``restarts`` times: a valley that bends away from the first directions
    is followed. Returns {"q", "hard_rmse", "from_rmse", "evaluations" (hard renders),
    "moves", "path" (time, q, rmse after each move), "restarts" (searches after the first),
    "stopped" ("floor": a search with no move, or the last restart at its finest step;
    "evaluations": the cap), "time_s"}."""
    t0 = time.perf_counter()
    q = np.asarray(q, np.float64)
    rmse = hard_rmse_of(problem)
    best = first = rmse(q)
    path, n = [], 1
    for restart in range(restarts + 1):
        moves = len(path)
        q, best, n, h = _pattern_search(problem, rmse, q, best, n, start, floor, evals, path, t0)
        if n >= evals or len(path) == moves:
            break
    return {
        "q": q,
        "hard_rmse": best,
        "from_rmse": first,
        "evaluations": n,
        "moves": len(path),
        "path": path,
        "restarts": restart,
        "stopped": "floor" if h < floor * best else "evaluations",
        "time_s": time.perf_counter() - t0,
    }


def _pattern_search(problem, rmse, q, best, n, h, floor, evals, path, t0):
    """One search of ``polish_hard`` from q (hard rmse best, n renders so far; ``rmse``:
    ``hard_rmse_of``), along the soft Jacobian's singular directions at q; appends its moves
    to path. Returns (q, its hard rmse, the renders so far, the last step size)."""
    import jax.numpy as jnp

    spec = problem.spec
    dtype = problem.data.targets[0].dtype
    J, _ = jacobian(problem, q)
    u = spec.u_of_q(q)
    dq_du = np.asarray(spec.dq_du(jnp.asarray(u, dtype)), np.float64)
    _, S, Vt = np.linalg.svd(J * dq_du, full_matrices=False)
    keep = S > 1e-6 * S[0]
    directions = Vt[keep] / S[keep, None]

    ones = jnp.ones(spec.size, dtype)

    def q_of(u):  # (one compiled program, shared by every search: ``q_of_scaled_u``)
        return np.asarray(spec.q_of_scaled_u(jnp.asarray(u, dtype), ones), np.float64)

    while h >= floor * best and n < evals:
        moved = False
        for d in directions:
            for sign in (1.0, -1.0):
                if n >= evals:
                    break
                trial = q_of(u + sign * h * d)
                value, n = rmse(trial), n + 1
                if value < best:
                    u, q, best, moved = u + sign * h * d, trial, value, True
                    path.append((time.perf_counter() - t0, q, value))
                    break
            if n >= evals:
                break
        if not moved:
            h /= 2
    return q, best, n, h


def polish_spread(problem, q, se, checks=POLISH_CHECKS, kick=KICK_SE, seed=0) -> dict:
    """Where polishes from nearby starts end: ``checks`` runs of ``polish_hard``, each from q
    moved by ``kick`` standard errors se in every component (random signs; none where se is
    not finite). Returns {"deviation": per component, the largest |end - q| over the runs;
    "hard_rmse": each run's; "evaluations", "time_s": over all}. A standard error is
    only a measure of the answer's uncertainty where the ends stay within a few of it: on a
    staircase of a loss, the search's own resolution may be coarser than the noise's."""
    t0 = time.perf_counter()
    spec = problem.spec
    q = np.asarray(q, np.float64)
    step = np.where(np.isfinite(se), se, 0.0) * kick
    rng = np.random.default_rng(seed)
    ends, values, n = [], [], 0
    for _ in range(checks):
        start = q + step * rng.choice([-1.0, 1.0], size=q.shape)
        start = np.where(np.isfinite(spec.u_of_q(start)), start, q)  # inside the ranges
        r = polish_hard(problem, start)
        ends.append(np.asarray(r["q"], np.float64))
        values.append(float(r["hard_rmse"]))
        n += r["evaluations"]
    deviation = np.max(np.abs(np.asarray(ends) - q), axis=0) if ends else np.zeros_like(q)
    return {
        "deviation": [float(x) for x in deviation],
        "hard_rmse": values,
        "evaluations": n,
        "time_s": time.perf_counter() - t0,
    }


def jacobian_scale(problem, q) -> np.ndarray:
    """|d r / d u_j| at q (1 where a column is 0): ``solve``'s scale for this problem."""
    import jax.numpy as jnp

    J, _ = jacobian(problem, q)
    u = jnp.asarray(problem.spec.u_of_q(q), problem.data.targets[0].dtype)
    dq_du = np.asarray(problem.spec.dq_du(u), np.float64)
    norms = np.linalg.norm(J, axis=0) * np.abs(dq_du)
    return np.where(np.isfinite(norms) & (norms > 0), norms, 1.0)


def solve_schedule(
    problem,
    solver: str = "lm",
    schedule=None,
    *,
    max_steps=None,
    progress=None,
    stage_steps: int = STAGE_STEPS,
    truth=None,
    correct: int = CORRECT_ROUNDS,
    polish: bool = True,
) -> FitResult:
    """``solve`` over a decreasing schedule of sigmas (default ``sigmas()``), each stage from
    the last one's q, then up to ``correct`` rounds of bias correction at CORRECT_BLUR times
    the last sigma (``corrected``; none where the last stage's model bias is below the
    noise); returns the result with ``result.stages`` (one dict per stage),
    ``result.corrections`` (one per round) and ``result.bias`` (the model bias against the
    noise, and the shift from the stage or round before the last, in standard errors).
    After the rounds, ``polish`` runs ``polish_hard`` from their answer (``result.polish``;
    its moves are the history's last entries, stage "polish")."""
    schedule = sigmas() if schedule is None else list(schedule)
    if not schedule:
        raise FitArgumentError("an empty sigma schedule")
    if correct < 0:
        raise FitArgumentError(f"{correct} bias-correction rounds: expected 0 or more")
    say = _say(progress)
    ratio = problem.gamma / problem.sigma
    noise = problem.noise_floor
    stages, rounds, q, previous = [], [], np.asarray(problem.q0, float), None
    polished = None
    clock = {"compile_s": 0.0, "wall_s": 0.0}
    history = []

    def run(staged, q, steps, stage):
        r = solve(
            staged,
            solver,
            max_steps=steps,
            progress=progress,
            truth=truth,
            uncertainty=False,
            scale=jacobian_scale(staged, q),
        )
        offset, first = (history[-1]["time_s"] if history else 0.0), len(history)
        history.extend(
            [
                dict(e, time_s=e["time_s"] + offset, iter=first + i, stage=stage)
                for i, e in enumerate(r.history[1:] if history else r.history)
            ]
        )
        clock["compile_s"] += r.compile_s
        clock["wall_s"] += r.wall_s
        return r

    for k, sigma in enumerate(schedule):
        t_stage = time.perf_counter()
        staged = problem.with_blur(sigma, sigma * ratio, q)
        last = k == len(schedule) - 1
        say(
            f"stage {k + 1} of at most {len(schedule)}: sigma {sigma:g} px, "
            f"gamma {sigma * ratio:.3g}"
        )
        r = run(staged, q, max_steps if last else min(stage_steps, max_steps or stage_steps), k)
        bias = model_bias(staged, r.q)
        below = noise is not None and bias <= noise
        spent = time.perf_counter() - t_stage
        stages.append(
            {
                "sigma": sigma,
                "gamma": sigma * ratio,
                "iterations": r.iterations,
                "loss": r.loss,
                "rmse": r.rmse,
                "model_bias": bias,
                "converged": r.converged,
                "message": r.message,
                "time_s": spent,
                "q": [float(x) for x in r.q],
                "analysis_s": spent - r.compile_s - r.wall_s,  # the rest: scale, bias, checks
            }
        )
        say(
            f"  sigma {sigma:g}: {r.iterations} iterations, rmse {r.rmse:.3e}, "
            f"model bias {bias:.3e}" + (f" (noise {noise:.3e})" if noise is not None else "")
        )
        previous, q, result = (q if k else None), np.asarray(r.q, float), r
        if below or last:
            break
    if correct and not below:
        t_round = time.perf_counter()
        sigma = CORRECT_BLUR * staged.sigma
        staged = problem.with_blur(sigma, sigma * ratio, q)
        at_q = _renders(staged, q)  # one render a round: for its targets and its hard rmse
        hard_rmse, expected = hard_fit(staged, q, noise, at_q)
        for k in range(correct):
            say(
                f"bias correction {k + 1} of at most {correct}: at sigma {staged.sigma:g} px, "
                f"hard rmse {hard_rmse:.3e}" + (f" (expected {expected:.3e})" if expected else "")
            )
            r = run(corrected(staged, q, at_q), q, CORRECT_STEPS, f"correction {k + 1}")
            at_r = _renders(staged, r.q)
            rmse_k, expected = hard_fit(staged, r.q, noise, at_r)
            gain = 1 - rmse_k / hard_rmse
            spent = time.perf_counter() - t_round
            rounds.append(
                {
                    "round": k + 1,
                    "sigma": staged.sigma,
                    "iterations": r.iterations,
                    "hard_rmse": rmse_k,
                    "expected_rmse": expected,
                    "gain": gain,
                    "time_s": spent,
                    "q": [float(x) for x in r.q],
                    "analysis_s": spent - r.compile_s - r.wall_s,  # renders, scale, checks
                }
            )
            say(f"  correction {k + 1}: {r.iterations} iterations, hard rmse {rmse_k:.3e}")
            t_round = time.perf_counter()
            if gain > 0:  # keep the best iterate of the hard residual
                previous, q, hard_rmse, at_q = q, np.asarray(r.q, float), rmse_k, at_r
            if gain < CORRECT_GAIN:
                break
        if polish:
            say(f"polish: a pattern search on the hard rmse, from {hard_rmse:.3e}")
            polished = polish_hard(staged, q)
            n_res, named = staged.n_residuals, _namer(staged)
            offset, first = history[-1]["time_s"], len(history)
            entry = functools.partial(_entry, n_res=n_res, truth=truth, named=named)
            history.extend(
                dict(entry(first + i, offset + t, 0.5 * v**2 * n_res, q=qi), stage="polish")
                for i, (t, qi, v) in enumerate(polished.pop("path"))  # the moves: history
            )
            clock["wall_s"] += polished["time_s"]
            if polished["hard_rmse"] < hard_rmse:
                previous, q, hard_rmse = q, polished["q"], polished["hard_rmse"]
                at_q = _renders(staged, q)
            polished["expected_rmse"] = hard_fit(staged, q, noise, at_q)[1]
            polished["q"] = [float(x) for x in q]
            say(
                f"  polish: hard rmse {hard_rmse:.3e} after {polished['evaluations']} hard "
                f"renders ({polished['moves']} moves, {polished['restarts']} restarts)"
            )
        plain, staged = staged, corrected(staged, q, at_q)  # its residual at q: the hard one
        n_res = staged.n_residuals
        result = dataclasses.replace(result, q=q, loss=0.5 * hard_rmse**2 * n_res, rmse=hard_rmse)
        if polished is not None:
            result.converged = polished["stopped"] == "floor"
            result.message = (
                "converged: the polish found no lower hard rmse at steps down to "
                f"{POLISH_FLOOR:g} of a standard error (it lowered the hard rmse from "
                f"{polished['from_rmse']:.3e} to {hard_rmse:.3e} in {polished['evaluations']} "
                "hard renders)"
                if result.converged
                else f"not converged: the polish stopped at its {POLISH_EVALS} hard renders"
            )
        else:
            result.converged = bool(rounds[-1]["gain"] < CORRECT_GAIN)
            result.message = (
                (
                    "converged: bias correction reached a fixed point (the last round "
                    f"lowered the hard rmse by {max(rounds[-1]['gain'], 0):.1%}, under "
                    f"{CORRECT_GAIN:.0%})"
                )
                if result.converged
                else (
                    f"not converged: {len(rounds)} bias-correction rounds were still lowering "
                    f"the hard rmse (the last by {rounds[-1]['gain']:.1%}); try more (--correct)"
                )
            )
    t_end = time.perf_counter()
    ident, se, meaningful = analyse(staged, q)  # the last stage's standard errors only
    if polished is not None:  # and at half its sigma, to see whether the blur moves them
        half = corrected(plain.with_blur(plain.sigma / 2, plain.gamma / 2, q), q)
        polished["stderr_half_sigma"] = [float(x) for x in analyse(half, q)[1]]
        say(f"checking the error bars: {POLISH_CHECKS} polishes from {KICK_SE:g} of them away")
        polished["spread"] = polish_spread(plain, q, se)
    result = dataclasses.replace(
        result,
        problem=staged,
        identifiability=ident,
        q_stderr=se,
        q_meaningful=meaningful,
        iterations=sum(s["iterations"] for s in stages + rounds),
        history=history,
        compile_s=clock["compile_s"],
        wall_s=clock["wall_s"],
    )
    corner = _degenerate_corner(staged.spec, q, ident)
    if corner:
        result.converged, result.message = False, corner
    elif "non_finite" in ident:
        result.converged, result.message = False, f"not converged: {ident['why']}"
    result.polish = polished
    _judge(result, stages, rounds, previous, noise)  # marks what model bias dominates
    _fill_params(result, q, se, result.q_meaningful)
    result.analysis_s = time.perf_counter() - t_end + sum(s["analysis_s"] for s in stages + rounds)
    return result


def short_of_optimum(rmse: float, bias: float, noise: float | None) -> str | None:
    """Why a fit whose rmse the targets' noise and the model's bias do not explain has not
    converged (None where they explain it, or the noise is unknown)."""
    if noise is None:
        return None
    expected = math.hypot(noise, bias)
    if rmse <= SHORT_FACTOR * expected:
        return None
    return (
        f"not converged: rmse {rmse:.3e} is {rmse / expected:.1f} times what the targets' noise "
        f"and the soft model's bias explain ({expected:.2e}): the fit stopped short of the "
        "model's optimum (a local minimum, or steps that no longer lower the loss); try a "
        "schedule with more stages or a start nearer the answer"
    )


def _judge(result, stages, rounds, previous, noise) -> None:
    """Mark the standard errors that model bias dominates (``q_meaningful``, before
    ``_fill_params`` nests it); record it in result.bias. After bias correction (rounds)
    the soft model's bias no longer enters the residual: what is left to judge is whether
    the rounds had settled (the last one's shift in standard errors) and the hard rmse
    against what the noise and the background leave (``hard_fit``)."""
    bias = stages[-1]["model_bias"]
    se = np.asarray(result.q_stderr, float)
    per_se = np.where(np.isfinite(se) & (se > 0), se, np.inf)  # divides into standard errors
    shift = np.abs(np.asarray(result.q, float) - previous) if previous is not None else None
    in_se = shift / per_se if shift is not None else None
    dominated = np.zeros(se.shape, bool)
    notes = []
    if result.polish is not None:  # the hard optimum: no soft stage's answer to compare
        shift = in_se = None
        half = np.asarray(result.polish["stderr_half_sigma"], float)
        ratio = np.maximum(se / half, half / se)
        dominated = ~(np.isfinite(ratio) & (ratio <= BLUR_SE_FACTOR)) & np.isfinite(se)
        components = result.problem.spec.components
        names = [c for c, d in zip(components, dominated) if d]
        sigma = rounds[-1]["sigma"] if rounds else stages[-1]["sigma"]
        notes.append(
            f"the standard errors at sigma {sigma:g} and {sigma / 2:g} px differ in "
            f"{', '.join(names)} by more than {BLUR_SE_FACTOR:g} times"
            if names
            else f"polished on the hard rmse; the standard errors at sigma {sigma:g} and "
            f"{sigma / 2:g} px agree within {BLUR_SE_FACTOR:g} times"
        )
        spread = result.polish.get("spread")
        if spread is not None:
            apart = np.asarray(spread["deviation"]) / per_se
            wide = apart > BIAS_SIGMAS
            dominated |= wide
            worst = int(np.argmax(apart)) if apart.size else 0
            which = ", ".join(c for c, w in zip(components, wide) if w)
            notes.append(
                f"polishes from {KICK_SE:g} standard errors away end up to {apart[worst]:.1f} of "
                f"them from the answer (in {components[worst]}): the hard rmse's staircase, "
                f"not the noise, sets the uncertainty of {which}"
                if wide.any()
                else f"polishes from {KICK_SE:g} standard errors away end within "
                f"{BIAS_SIGMAS:g} of them"
            )
    if noise is not None and bias > noise and not rounds:
        dominated[:] = True
        notes.append(_above_noise_note(bias, stages[-1]["sigma"], noise))
    if in_se is not None and np.any(in_se > BIAS_SIGMAS):
        dominated |= in_se > BIAS_SIGMAS
        names = [c for c, d in zip(result.problem.spec.components, in_se > BIAS_SIGMAS) if d]
        before = (  # (a polished result has no shift: its answer is the hard model's)
            "the bias-correction round before"
            if len(rounds) > 1
            else "the last stage"
            if rounds
            else f"the stage before, at sigma {stages[-2]['sigma']:g} px"
        )
        notes.append(
            f"{before} differs in {', '.join(names)} by more than {BIAS_SIGMAS:g} standard errors"
        )
    if noise is None:
        notes.append(
            "the targets' noise is unknown (float images): the bias is not compared with it"
        )
    # Not at an optimum: no standard error of it means anything.
    if rounds:
        last = result.polish or rounds[-1]
        short = short_of_hard_optimum(
            result.rmse,
            last["expected_rmse"],
            result.problem.n_residuals,
            result.polish is not None,
        )
    else:
        short = short_of_optimum(result.rmse, bias, noise)
    _record(result, bias, stages[-1]["sigma"], stages[-1]["gamma"], noise, dominated, notes,
            short, rounds, shift, in_se)  # fmt: skip
    result.stages = stages
    result.corrections = rounds


def judge_plain(result) -> None:
    """``_judge`` for a fit without a schedule that moves the camera in soft mode
    (``solvers.solve``), against quantised targets: its standard errors take the residual
    for noise, but part of it is the soft model's bias against the hard targets. Where that
    bias at the answer is above the targets' noise, the answer is the soft model's optimum
    and model bias dominates the standard errors: none is meaningful, and the message says
    so. Where the rmse is far above what the noise and the bias explain, the fit is not at
    an optimum (``short_of_optimum``). Float targets (noise unknown) are not judged."""
    problem = result.problem
    noise = problem.noise_floor
    if noise is None:
        return
    bias = model_bias(problem, result.q)
    above = bias > noise
    if above:
        notes = [_above_noise_note(bias, problem.sigma, noise)]
        notes.append("--schedule fits down to where it is below")
    else:
        below = (
            f"the soft model's bias, {bias:.2e} rms at sigma {problem.sigma:g} px, is below "
            f"the targets' noise, {noise:.2e}"
        )
        notes = [below]
    dominated = np.full(np.shape(result.q_stderr), above)
    short = short_of_optimum(result.rmse, bias, noise)
    _record(result, bias, problem.sigma, problem.gamma, noise, dominated, notes, short, (),
            None, None)  # fmt: skip


def _above_noise_note(bias, sigma, noise) -> str:
    return (
        f"the soft model's bias ({bias:.2e} rms at sigma {sigma:g} px) "
        f"is above the targets' noise ({noise:.2e})"
    )


def _record(result, bias, sigma, gamma, noise, dominated, notes, short, rounds, shift, in_se):
    """``_judge``'s verdict into the result: result.bias, the message (a fit not at an
    optimum is not converged; a converged one says what it converged to) and the standard
    errors left meaningful (none where it is not at an optimum)."""
    if short:
        dominated[:] = True
        message = "no standard error is meaningful: the fit is not at an optimum"
    elif dominated.any() and result.polish is not None:  # the hard model's own optimum
        message = "some standard errors are not meaningful: " + "; ".join(notes)
    elif dominated.any():
        message = "model bias dominates the standard errors: " + "; ".join(notes)
    else:
        message = "the standard errors are not dominated by model bias"
        message += f" ({'; '.join(notes)})" if notes else ""
        if rounds:
            message += (
                f" (bias-corrected at sigma {rounds[-1]['sigma']:g} px: the soft "
                "model's bias is taken out of the residual)"
            )
    result.bias = {
        "model_bias": bias,
        "noise": noise,
        "sigma": sigma,
        "gamma": gamma,
        "dominated": bool(dominated.any()),
        "message": message,
        "corrected": bool(rounds),
        "correction_sigma": rounds[-1]["sigma"] if rounds else None,
        "shift_from_previous_stage": None if shift is None else [float(x) for x in shift],
        "shift_in_stderr": None if in_se is None else [float(x) for x in in_se],
    }
    if short and result.converged:
        result.converged, result.message = False, short
    if dominated.any() and result.converged:  # converged, to the soft model's optimum
        result.message += (
            "; some standard errors are not meaningful (result.bias says why): those values "
            "may be off by more than them"
            if result.polish is not None
            else "; model bias dominates some standard errors: those values may be off by more "
            "than them"
            if rounds
            else "; that is the soft model's optimum, and model bias dominates its "
            "standard errors: the values may be off by more than them"
        )
    result.q_meaningful = np.asarray(result.q_meaningful, bool) & ~dominated


def short_of_hard_optimum(
    rmse: float, expected: float | None, m: int, polished=False
) -> str | None:
    """Why a bias-corrected fit of m residuals whose hard rmse is above what the noise and
    the background leave (``hard_fit``), by more than ``hard_tolerance(m)``, has not
    converged (None where it is not, or unknown)."""
    if expected is None or rmse <= hard_tolerance(m) * expected:
        return None
    return (
        f"not converged: the hard rmse {rmse:.3e} is {rmse / expected:.3g} times what the "
        f"targets' noise and the background leave ({expected:.2e}): the rounds "
        f"{'and the polish ' if polished else ''}stopped short of the hard model's optimum "
        "(a local minimum, rounds that no longer lower it, or a scene that cannot match the "
        "target); "
        "try a start nearer the answer"
    )


def _say(progress):
    if progress is None or progress is False:
        return lambda text: None
    if callable(progress):
        return lambda text: progress({"message": text})
    import sys

    return lambda text: print(text, file=sys.stderr)
