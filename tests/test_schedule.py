"""fitting.schedule: coarse-to-fine over sigma for fits that move the camera, the solver's
scaled steps, and the model bias the result reports."""

from __future__ import annotations

import dataclasses
import time

import jax.numpy as jnp
import numpy as np
import pytest

from diffgz.presets import default_scene
from fitting import FitError, build_problem, solve, synthetic_target
from fitting.schedule import CORRECT_BLUR
from fitting.schedule import (
    POLISH_CHECKS,
    POLISH_RESTARTS,
    SCHEDULE_FLOOR,
    SCHEDULE_START,
    corrected,
    hard_fit,
    hard_rmse,
    hard_tolerance,
    parse_schedule,
    polish_hard,
    polish_spread,
    short_of_hard_optimum,
    short_of_optimum,
    sigmas,
    solve_schedule,
)


def test_schedules_parse_and_bad_ones_say_why():
    auto = parse_schedule("auto")
    assert auto == sigmas() and auto[0] == SCHEDULE_START and auto[-1] == SCHEDULE_FLOOR
    assert all(abs(b - a / 2**0.5) < 1e-15 for a, b in zip(auto, auto[1:]))  # sqrt 2 steps
    assert all(b == a / 2 for a, b in zip(auto, auto[2:]))
    assert parse_schedule("none") is None and parse_schedule("4,1,0.25") == [4.0, 1.0, 0.25]
    for bad, why in [("4,4", "must decrease"), ("1,2", "must decrease"), ("2,-1", "positive"),
                     ("2,x", "expected auto, none or sigmas"), ("nan", "positive")]:  # fmt: skip
        with pytest.raises(FitError, match=why):
            parse_schedule(bad)
    with pytest.raises(FitError, match="expected 0 < floor <= start"):
        sigmas(1.0, 2.0)


def test_a_stop_that_noise_and_bias_do_not_explain_is_not_converged():
    """The teapot's figures (256 px, sigma 1/32): at the truth rmse 3.0e-3 with a model bias of
    2.4e-3; a fit that stalled 0.03 from it, rmse 5.8e-3 with a bias of 2.9e-3."""
    noise = 1.128e-3
    assert short_of_optimum(3.0e-3, 2.4e-3, noise) is None
    why = short_of_optimum(5.76e-3, 2.9e-3, noise)
    assert why.startswith("not converged: rmse 5.760e-03 is 1.9 times") and "short of" in why
    assert short_of_optimum(1.0, 0.0, None) is None  # float targets: no known noise


@pytest.fixture(scope="module")
def fov_problem():
    """The torus at 24 px against its own 8-bit hard render, fov and kd fitted in soft mode."""
    scene = default_scene(24, 24)
    target = synthetic_target(scene, quantize=True)
    problem = build_problem(scene, target, "fov,kd", mode="soft", cache=False)
    return scene, problem.with_blur(0.5, 0.01)


def test_a_corrected_problem_has_the_hard_residual_at_its_q(fov_problem):
    """Deferred correction: target + mask (soft - hard) at q, so the soft residual there is
    the hard one; same shapes, so the same compiled programs."""
    scene, problem = fov_problem
    q = problem.spec.q_of_scene(scene) + np.array([1.5, 0.05, -0.05, 0.02])
    fixed = corrected(problem, q)
    hard = np.asarray(problem.render(q, mode="hard"), np.float64)
    target = np.asarray(problem.data.targets[0], np.float64)
    mask = np.asarray(problem.data.masks[0], np.float64)
    r = np.asarray(fixed.residual(jnp.asarray(q, jnp.float32), fixed.data), np.float64)
    np.testing.assert_allclose(r, (mask * (hard - target)).reshape(-1), atol=2e-6)
    soft = np.asarray(problem.render(q), np.float64)
    assert np.abs(soft - hard).max() > 0.05  # the soft model's bias is what was taken out
    assert [t.shape for t in fixed.data.targets] == [t.shape for t in problem.data.targets]
    assert fixed.data.targets[0].dtype == problem.data.targets[0].dtype
    np.testing.assert_array_equal(np.asarray(problem.data.targets[0]), target)  # not changed
    rmse, _ = hard_fit(problem, q, problem.noise_floor)
    np.testing.assert_allclose(rmse, np.sqrt(np.sum(r * r) / r.size), rtol=1e-5)


def test_the_hard_rmse_expected_at_the_optimum(fov_problem):
    """At the truth, the hard residual is the target's rounding: the noise where the torus
    is drawn, the background's fixed bin-edge residual (-8/4095) where it is not. A fov 1.5
    degrees off moves the silhouette, whose pixels count only up to half a bin."""
    scene, problem = fov_problem
    noise = problem.noise_floor
    truth = problem.spec.q_of_scene(scene)
    rmse, expected = hard_fit(problem, truth, noise)
    assert noise < expected < 3**0.5 * noise  # half a bin is sqrt(3) noise
    assert 0.7 * expected < rmse < 1.3 * expected, (rmse, expected)
    m = problem.n_residuals
    assert short_of_hard_optimum(rmse, expected, m) is None
    # The tolerance: 1 + max(1%, 2 / sqrt(m)), here 4.8% (24 px); the truth is within 0.3%.
    assert hard_tolerance(m) == pytest.approx(1 + 2 / m**0.5) and rmse < 1.003 * expected
    assert hard_tolerance(10**6) == 1.01
    assert short_of_hard_optimum(1.05 * expected, expected, m) is not None
    off, expected_off = hard_fit(problem, truth + np.array([1.5, 0, 0, 0]), noise)
    assert off > 5 * expected_off and expected_off < 3**0.5 * noise
    why = short_of_hard_optimum(off, expected_off, m)
    assert why.startswith("not converged: the hard rmse") and "the background leave" in why
    assert hard_fit(problem, truth, None)[1] is None and short_of_hard_optimum(1.0, None, m) is None


@pytest.mark.slow
@pytest.mark.slow
def test_the_polish_lowers_the_hard_rmse_move_by_move(fov_problem):
    """polish_hard from a fov 0.5 degrees off: each move lowers the hard rmse (hard_rmse is
    hard_fit's), it ends at the truth's at its finest step, and it stops at a cap of renders
    where it is given one. It is the end of a fit, a local search: from 1.5 degrees off (a
    hard rmse 20 times the truth's) its steps are too small to get there."""
    scene, problem = fov_problem
    truth = problem.spec.q_of_scene(scene)
    q = truth + np.array([0.5, 0.0, 0.0, 0.0])
    start = hard_rmse(problem, q)
    assert start == pytest.approx(hard_fit(problem, q, problem.noise_floor)[0], rel=1e-12)
    p = polish_hard(problem, q)
    assert p["from_rmse"] == start and p["stopped"] == "floor" and p["moves"] == len(p["path"])
    values = [v for _, _, v in p["path"]]
    assert all(b < a for a, b in zip([start, *values], values)) and values[-1] == p["hard_rmse"]
    np.testing.assert_allclose(p["path"][-1][1], p["q"])
    np.testing.assert_allclose(hard_rmse(problem, p["q"]), p["hard_rmse"], rtol=1e-12)
    expected = hard_fit(problem, truth, problem.noise_floor)[1]
    assert p["hard_rmse"] < hard_tolerance(problem.n_residuals) * expected < start / 3
    assert 0 <= p["restarts"] <= POLISH_RESTARTS  # each restart after one that moved
    assert abs(p["q"][0] - truth[0]) < 0.01  # the fov, from 0.5 degrees off
    far = polish_hard(problem, truth + np.array([1.5, 0.0, 0.0, 0.0]))
    assert far["hard_rmse"] > 10 * p["hard_rmse"]  # local: not from 1.5 degrees off
    capped = polish_hard(problem, q, evals=5)
    assert capped["stopped"] == "evaluations" and capped["evaluations"] == 5
    # Polishes from 4 (made-up) standard errors away: where they end, per component.
    se = np.array([0.01, 1e-3, 1e-3, 1e-3])
    spread = polish_spread(problem, p["q"], se)
    assert len(spread["deviation"]) == 4 and len(spread["hard_rmse"]) == POLISH_CHECKS
    assert spread["evaluations"] >= POLISH_CHECKS and spread["time_s"] > 0
    assert spread["deviation"][0] <= 4 * se[0] + 1e-9  # each returns towards the optimum
    assert all(v <= 2 * p["hard_rmse"] for v in spread["hard_rmse"])
    same = polish_spread(problem, p["q"], np.full(4, np.nan))  # no kick: each ends where it began
    assert same["deviation"] == [0.0] * 4


def test_a_plain_soft_camera_fit_says_when_model_bias_dominates(fov_problem):
    """Without a schedule, a soft fit that moves the camera against a quantised hard target
    ends at the soft model's optimum: its standard errors take the residual for noise.
    Where the soft model's bias there is above the target's noise the result says so, and
    calls no standard error meaningful (issue 11: a pose fit 150 standard errors off the
    truth was reported as converged, its errors meaningful)."""
    from fitting.schedule import model_bias

    scene, problem = fov_problem
    truth = problem.spec.q_of_scene(scene)
    start = dataclasses.replace(problem, q0=truth + np.array([1.0, 0.03, -0.03, 0.02]))
    result = solve(start, "lm")
    bias = result.bias
    assert bias is not None and bias["noise"] == problem.noise_floor
    np.testing.assert_allclose(bias["model_bias"], model_bias(problem, result.q), rtol=1e-6)
    assert bias["model_bias"] > bias["noise"], bias  # sigma 0.5 px at 24 px: well above
    assert bias["dominated"] and not np.any(result.q_meaningful)
    assert "model bias dominates the standard errors" in bias["message"]
    assert "--schedule" in bias["message"]
    if result.converged:
        assert "the soft model's optimum, and model bias dominates" in result.message
    assert not any(v for field in result.meaningful.values() for v in field.values())
    assert result.to_json()["bias"] == bias  # (a hard-mode fit has none: test_fitting)


def test_a_schedule_needs_a_soft_fit_that_moves_the_camera():
    scene = default_scene(16, 16)
    target = synthetic_target(scene)
    for mode in ("hard", "soft"):
        problem = build_problem(scene, target, "kd", mode=mode, cache=False)
        with pytest.raises(
            FitError, match="a sigma schedule needs a soft-mode fit that moves the camera"
        ):
            problem.with_blur(1.0, 0.01)


def test_scaled_steps_reach_the_same_answer():
    """``solve(scale=...)`` steps in u * scale: another path, the same minimum, the same
    reported q (in the scene's units, not the solver's)."""
    scene = default_scene(16, 16)
    problem = build_problem(scene, synthetic_target(scene), "kd,spec", "kd=0.3,spec=5", cache=False)
    plain = solve(problem, "lm", uncertainty=False)
    scaled = solve(problem, "lm", uncertainty=False, scale=np.array([30.0, 0.2, 5.0, 0.05]))
    assert plain.converged and scaled.converged, (plain.message, scaled.message)
    truth = problem.spec.q_of_scene(scene)
    np.testing.assert_allclose(plain.q, truth, rtol=2e-3)
    np.testing.assert_allclose(scaled.q, truth, rtol=2e-3)
    assert scaled.history[0]["q"] == plain.history[0]["q"]  # history in q, whatever the scale


@pytest.mark.slow
def test_a_schedule_fits_the_field_of_view_and_reports_its_bias():
    """fov from 3 degrees off, against a hard 8-bit target: each stage starts where the last
    ended, at half its sigma, then bias-correction rounds; the result's error bars cover the
    truth, or it says that model bias dominates them, or that the fit is not at an optimum."""
    scene = default_scene(48, 48)
    target = synthetic_target(scene, quantize=True)
    fov = float(scene.camera.fov)
    problem = build_problem(
        scene, target, "fov,kd", {"fov": fov + 3, "kd": 0.5}, mode="soft", sigma=1.0
    )
    t0 = time.perf_counter()
    result = solve_schedule(problem, "lm", [2.0, 1.0, 0.5])
    elapsed = time.perf_counter() - t0
    parts = result.compile_s + result.wall_s + result.analysis_s  # the result's times add up
    assert abs(parts - elapsed) <= 0.1 * elapsed, (parts, elapsed)
    stages = result.stages
    assert [s["sigma"] for s in stages] == [2.0, 1.0, 0.5][: len(stages)] and len(stages) >= 2
    assert all(abs(s["gamma"] - s["sigma"] * 0.01) < 1e-12 for s in stages)  # gamma / sigma kept
    # The model bias falls with sigma; the last stage's is what the result compares with the noise.
    biases = [s["model_bias"] for s in stages]
    assert all(b < a for a, b in zip(biases, biases[1:])), biases
    bias = result.bias
    assert bias["model_bias"] == biases[-1] and bias["noise"] == problem.noise_floor
    assert bias["shift_in_stderr"] is None  # polished: no soft stage's answer to compare
    # From 3 degrees off to within 1 (0.42 measured: at K = 4 half of this torus' pixels hold
    # more candidates than K, and the loss ripples); the hard rmse stays far above what the
    # noise and the background leave, and the result says so.
    assert abs(result.params["camera"]["fov"] - fov) < 1.0
    rounds = result.corrections
    assert (
        rounds
        and bias["corrected"]
        and all(c["sigma"] == CORRECT_BLUR * stages[-1]["sigma"] for c in rounds)
    )
    first, _ = hard_fit(problem, np.asarray(stages[-1]["q"]), problem.noise_floor)
    polish = result.polish  # the pattern search on the hard rmse, from the rounds' best
    assert polish["from_rmse"] == min(c["hard_rmse"] for c in rounds) <= first
    assert result.rmse == polish["hard_rmse"] <= polish["from_rmse"]
    np.testing.assert_allclose(result.rmse, hard_fit(problem, result.q, problem.noise_floor)[0])
    moves = [e for e in result.history if e["stage"] == "polish"]
    assert len(moves) == polish["moves"] and polish["evaluations"] > polish["moves"]
    assert [e["rmse"] for e in moves] == sorted(e["rmse"] for e in moves)[::-1]  # each lower
    if moves:
        np.testing.assert_allclose(moves[-1]["q"], result.q, rtol=1e-6)
    if result.rmse > hard_tolerance(problem.n_residuals) * polish["expected_rmse"]:
        assert not result.converged and "the background leave" in result.message
        assert not np.any(result.q_meaningful) and "not at an optimum" in bias["message"]
    # Honest error bars: each component is within 3 standard errors of the truth, or the
    # result says that model bias dominates and does not call its standard error meaningful.
    truth = problem.spec.q_of_scene(scene)
    covered = np.abs(result.q - truth) <= 3 * np.asarray(result.q_stderr)
    meaningful = np.asarray(result.q_meaningful)
    assert np.all(covered | ~meaningful), (result.q - truth, result.q_stderr, meaningful)
    if not np.all(covered):
        assert bias["dominated"], bias
    if bias["dominated"] and result.converged:  # a converged message says what it converged to
        assert "some standard errors are not meaningful" in result.message, result.message
    if bias["model_bias"] > bias["noise"] and not rounds:
        assert bias["dominated"] and not np.any(meaningful)
    # One history over the stages, numbered on, in time order.
    its = [e["iter"] for e in result.history]
    assert its == list(range(len(its)))
    assert len(its) == 1 + sum(s["iterations"] for s in stages + rounds) + polish["moves"]
    times = [e["time_s"] for e in result.history]
    assert all(b >= a for a, b in zip(times, times[1:]))


def test_error_bars_that_nearby_polishes_do_not_reproduce_are_not_meaningful():
    """_judge on a made-up polished result: a component whose checking polishes end more than
    3 of its standard errors from the answer loses its error bar, with the reason; the others
    keep theirs, and the fit stays converged (its hard rmse is the expected one)."""
    import types

    from fitting.schedule import KICK_SE, _judge

    se = np.array([1e-4, 2e-5, 0.02])
    spec = types.SimpleNamespace(components=["camera[x]", "kd[r]", "spec"])
    problem = types.SimpleNamespace(spec=spec, n_residuals=10**5)
    polish = {
        "expected_rmse": 1e-3,
        "stderr_half_sigma": list(se * 1.1),  # the blur check passes
        "spread": {"deviation": [12.6e-4, 1e-5, 0.01]},  # 12.6, 0.5 and 0.5 of them
    }
    result = types.SimpleNamespace(
        problem=problem,
        q=np.array([13.2, 0.7, 32.0]),
        q_stderr=se,
        q_meaningful=np.ones(3, bool),
        rmse=1e-3,
        converged=True,
        message="converged: the polish found no lower hard rmse",
        polish=polish,
    )
    stages = [{"model_bias": 2e-3, "sigma": 0.03125, "gamma": 6e-4}]
    rounds = [{"sigma": 0.0625, "expected_rmse": 1e-3}]
    _judge(result, stages, rounds, None, 1.1e-3)
    assert list(result.q_meaningful) == [False, True, True]
    assert result.converged and "some standard errors are not meaningful" in result.message
    message = result.bias["message"]
    assert message.startswith("some standard errors are not meaningful")
    assert f"polishes from {KICK_SE:g} standard errors away end up to 12.6 of them" in message
    assert "sets the uncertainty of camera[x]" in message and "kd[r]" not in message
