"""Material and light fitting (fitting/): the course's reference fit, synthetic recovery,
uncertainty, gauge detection, quantisation model, targets and the command line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import equinox as eqx
import numpy as np
import pytest

import diffgz
from diffgz.presets import default_scene
import fitting.targets
from fitting import FitError, build_problem, relative_error, solve, synthetic_target
from fitting.bijectors import EDGE
from fitting.params import make_spec, parse_init
from fitting.targets import decode
from fitting.uncertainty import analyse

REFERENCE_INIT = "kd=0.3,ks=0.8,ka=0.3,spec=5"


ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def reference(course):
    """The teapot pot4.cam.p and the course's 8-bit image of it."""
    return diffgz.load_scene(course.scenes / "pot4.cam.p.json"), course.hw4 / "pot4.cam.p.ppm"


@pytest.mark.slow
def test_reference_material_fit(reference):
    """The course's own 8-bit image, lights known: Ka, Kd, Ks, spec from far away."""
    scene, target = reference
    problem = build_problem(scene, target, "ka,kd,ks,spec", REFERENCE_INIT)
    result = solve(problem, "lm")
    m = result.params["material"]
    assert result.converged, result.message
    np.testing.assert_allclose(m["kd"], 0.7, atol=0.005)
    np.testing.assert_allclose(m["ks"], 0.3, atol=0.005)
    np.testing.assert_allclose(m["ka"], 0.1, atol=0.005)
    assert abs(m["spec"] - 32) <= 0.5
    assert result.identifiability["identifiable"] and result.identifiability["rank"] == 10
    # The standard errors are small, finite and meaningful; the residual is the rounding's.
    se = result.stderr["material"]
    assert all(0 < e < 0.005 for e in se["kd"] + se["ks"] + se["ka"]) and 0 < se["spec"] < 0.5
    assert 0.0008 < result.identifiability["residual_sd"] < 0.004
    # Hard mode has no soft model whose bias would enter the residual: not judged for it.
    assert result.bias is None and "bias" not in result.to_json()
    # The standard errors cover the truth (the scene file's values) at 3 sigma.
    truth = {"ka": [0.1] * 3, "kd": [0.7] * 3, "ks": [0.3] * 3, "spec": [32.0]}
    for name, values in truth.items():
        z = (np.atleast_1d(m[name]) - values) / np.atleast_1d(se[name])
        assert np.all(np.abs(z) < 3), (name, z)
    # By default only the foreground counts: the background, which no fitted value changes,
    # carries no residual. Counted, it is the 8-bit bin's bias, -8/4095 on every pixel
    # (the course's background 2048 sits on a bin edge, and is read at the bin centre).
    assert problem.mask == "foreground"
    background = np.asarray(diffgz.rasterize(scene).background) == 1
    every = build_problem(scene, target, "ka,kd,ks,spec", REFERENCE_INIT, mask="all")
    r_all = np.asarray(every.residual(result.q, every.data)).reshape(scene.height, scene.width, 3)
    np.testing.assert_allclose(r_all[background], -8 / 4095, atol=1e-6)
    r_fg = np.asarray(problem.residual(result.q, problem.data)).reshape(
        scene.height, scene.width, 3
    )
    assert np.all(r_fg[background] == 0) and problem.n_residuals == 3 * int(np.sum(~background))


@pytest.mark.slow
def test_reference_light_fit(reference):
    scene, target = reference
    result = solve(build_problem(scene, target, "lights", "lights=0.5"), "lm")
    colors = [light["color"] for light in result.params["lights"]]
    np.testing.assert_allclose(colors, np.asarray(scene.lights.color), atol=0.01)
    assert result.converged


@pytest.mark.slow
def test_bin_centres_beat_the_naive_reading(reference):
    """The HW4 display's bin centre (16 v + 8) / 4095, not v / 255: the naive reading biases
    Ka by about 6% and Kd by about 0.4% on the reference image."""
    v = np.arange(256, dtype=np.uint8).reshape(16, 16, 1).repeat(3, -1)
    np.testing.assert_allclose(decode(v, "hw4").image, (16 * v.astype(float) + 8) / 4095)
    np.testing.assert_allclose(decode(v, "linear").image, v / 255.0)
    scene, target = reference
    fits = {
        enc: solve(
            build_problem(scene, target, "ka,kd", "ka=0.3,kd=0.3", encoding=enc),
            "lm",
            uncertainty=False,
        )
        for enc in ("hw4", "linear")
    }
    err = {e: np.abs(np.asarray(r.params["material"]["kd"]) - 0.7).max() for e, r in fits.items()}
    ka_err = {
        e: np.abs(np.asarray(r.params["material"]["ka"]) - 0.1).max() for e, r in fits.items()
    }
    assert err["hw4"] < 0.0005 < 0.002 < err["linear"]
    assert ka_err["hw4"] < 0.001 < 0.004 < ka_err["linear"]


@pytest.fixture
def small_teapot(course):
    """pot4.cam.p at 128 x 128."""
    return diffgz.load_scene(course.scenes / "pot4.cam.p.json").replace(width=128, height=128)


@pytest.mark.slow
def test_noiseless_synthetic_recovery_with_the_gauge_fixed(small_teapot):
    scene = small_teapot
    target = synthetic_target(scene)
    problem = build_problem(
        scene, target, "kd,ks,spec,lights", "kd=0.4,ks=0.5,spec=10,lights=0.5", gauge="fix"
    )
    assert problem.spec.held == ("light0",) and "light0" not in problem.spec.names
    truth = problem.spec.q_of_scene(scene)
    result = solve(problem, "lm", truth=truth)
    assert relative_error(result.q, truth) <= 1e-4
    assert result.history[-1]["param_error"] <= 1e-4 and result.history[0]["param_error"] > 0.1


@pytest.mark.slow
def test_noisy_errors_lie_within_three_standard_errors(small_teapot):
    scene = small_teapot
    target = synthetic_target(scene, noise=1 / 255, seed=0)
    problem = build_problem(
        scene, target, "kd,ks,spec,lights", "kd=0.4,ks=0.5,spec=10,lights=0.5", gauge="fix"
    )
    truth = problem.spec.q_of_scene(scene)
    # (steps in u scaled unevenly: the same optimum, and J back in q without the scale)
    result = solve(problem, "lm", scale=np.linspace(0.5, 2.0, problem.spec.size))
    q, se, meaningful = result.q, result.q_stderr, result.q_meaningful
    assert meaningful.all() and np.all(np.isfinite(se)) and np.all(se > 0)
    z = np.abs(q - truth) / se
    assert z.max() <= 3, dict(zip(problem.spec.components, z.round(2)))
    # The residual variance is the noise's: sd 1/255 within 5%.
    assert result.identifiability["residual_sd"] == pytest.approx(1 / 255, rel=0.05)
    # solve's J and r come from the solver's state (its linearisation at the accepted step):
    # the same standard errors as the residual's own jacfwd at q gives.
    report, se_jacfwd, meaningful_jacfwd = analyse(problem, q)
    np.testing.assert_allclose(se, se_jacfwd, rtol=1e-4)
    assert (meaningful == meaningful_jacfwd).all() and report["rank"] == result.identifiability[
        "rank"
    ]


@pytest.mark.slow
def test_gauge_ambiguous_request_is_refused_or_reported():
    from diffgz.scene import material

    scene = default_scene(48, 48)
    target = synthetic_target(scene)
    with pytest.raises(
        FitError, match="kd, ks and every light colour are not identifiable together.*--gauge fix"
    ):
        build_problem(scene, target, "kd,ks,lights")
    with pytest.raises(FitError, match="ka and ambient"):
        build_problem(scene, target, "ka,ambient")
    # Kd and every light colour: a gauge when nothing else carries the lights' scale (no
    # specular term); with Ks held, the highlights pin it and the request is identifiable.
    m = scene.material
    matte = eqx.tree_at(lambda s: s.material, scene, material(m.ka, m.kd, [0, 0, 0], m.spec))
    matte_target = synthetic_target(matte)
    with pytest.raises(FitError, match="kd and every light colour are not identifiable together"):
        build_problem(matte, matte_target, "kd,lights")
    glossy = solve(build_problem(scene, target, "kd,lights", "kd=0.5"), "lm")
    assert glossy.identifiability["identifiable"] and glossy.identifiability["condition"] < 1e3
    np.testing.assert_allclose(glossy.params["material"]["kd"], np.asarray(m.kd), atol=1e-4)
    result = solve(build_problem(matte, matte_target, "kd,lights", "kd=0.5", gauge="report"), "lm")
    ident = result.identifiability
    assert not ident["identifiable"] and ident["rank"] <= ident["n_params"] - 1
    directions = [set(d["direction"]) for d in ident["null_directions"]]
    assert any({"kd[r]", "light0[r]"} <= d for d in directions)
    assert (
        result.stderr["material"]["kd"][0] is None and result.meaningful["material"]["kd"] is False
    )


@pytest.mark.slow
def test_several_targets_share_the_parameters():
    """Two lightings of one geometry: the material is fitted to both at once."""
    scene = default_scene(48, 48)
    relit = eqx.tree_at(lambda s: s.lights.color, scene, scene.lights.color[::-1])
    targets = [synthetic_target(scene), synthetic_target(relit)]
    problem = build_problem([scene, relit], targets, "kd,ks,spec", "kd=0.3,ks=0.6,spec=8")
    # the default mask: foreground
    covered = int(np.sum(np.asarray(diffgz.rasterize(scene).background) < 1))
    assert 0 < covered < 48 * 48 and problem.n_residuals == 2 * covered * 3
    result = solve(problem, "lm", truth=problem.spec.q_of_scene(scene))
    assert result.history[-1]["param_error"] < 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["gn", "dogleg", "bfgs", "adam"])
def test_every_solver_recovers_the_material(solver):
    """The quick report's fit (Ka, Kd, Ks and spec of the teapot at 64 px, or of the torus)
    by each solver: the programs of notebook 03's quick report, compiled once."""
    from fitting.report import run_one

    result, _ = run_one(64, "hard", "none", solver, 3000 if solver == "adam" else None)
    assert result.history[-1]["param_error"] < (2e-3 if solver == "adam" else 1e-4)
    assert all(np.isfinite(e["loss"]) for e in result.history)
    times = [e["time_s"] for e in result.history]
    assert times == sorted(times) and result.iterations == len(result.history) - 1


@pytest.mark.slow
def test_soft_mode_fits_the_field_of_view():
    """Camera fields move edges: soft mode only, rendered through the soft rasteriser."""
    scene = default_scene(48, 48)
    with pytest.raises(FitError, match="use --mode soft"):
        build_problem(scene, synthetic_target(scene), "fov")
    target = synthetic_target(scene, mode="soft", sigma=1.0, gamma=0.01)
    fov = float(scene.camera.fov)
    problem = build_problem(
        scene, target, "fov,kd", {"fov": fov + 3, "kd": 0.5}, mode="soft", sigma=1.0
    )
    result = solve(problem, "lm")
    assert abs(result.params["camera"]["fov"] - fov) < 0.01
    np.testing.assert_allclose(
        result.params["material"]["kd"], np.asarray(scene.material.kd), atol=1e-3
    )


@pytest.mark.slow
def test_parameter_ranges_and_parsing():
    scene = default_scene(32, 32)
    assert parse_init("kd=0.7/0.6/0.5,spec=5")["kd"].tolist() == [0.7, 0.6, 0.5]
    for bad, message in [
        ("kd=1.5", r"kd=1.5 is outside its range \[0, 1\]"),
        ("spec=0", "spec=0 is outside its range"),
        ("lights=-1", "outside its range"),
        ("kd=abc", "not a number"),
        ("kd", "expected name=value"),
        ("ks=0.5", "not a fitted parameter"),
    ]:
        with pytest.raises(FitError, match=message):
            build_problem(scene, synthetic_target(scene), "kd,spec,lights", bad, gauge="report")
    with pytest.raises(FitError, match="unknown parameter 'shininess'"):
        make_spec(["kd", "shininess"], scene)
    with pytest.raises(FitError, match="the scene has 3 light"):
        make_spec(["light7"], scene)
    # A boundary init starts just inside: kd = 0 is EDGE, not a stuck -inf.
    problem = build_problem(scene, synthetic_target(scene), "kd", "kd=0")
    assert np.isfinite(problem.spec.u_of_q(problem.q0)).all()
    assert solve(problem, "lm", uncertainty=False).q.min() > EDGE


@pytest.mark.slow
def test_target_checks(tmp_path):
    scene = default_scene(32, 32)
    with pytest.raises(FitError, match="the target is 16x16, the scene renders 32x32"):
        build_problem(scene, np.zeros((16, 16, 3), np.uint8), "kd")
    with pytest.raises(FitError, match="single-channel"):
        build_problem(scene, np.zeros((32, 32), np.uint8), "kd")
    with pytest.raises(FitError, match="transparent"):
        build_problem(scene, np.zeros((32, 32, 4), np.uint8), "kd")
    with pytest.raises(FitError, match="NaN or Inf"):
        build_problem(scene, np.full((32, 32, 3), np.nan), "kd")
    with pytest.raises(diffgz.InputFileError, match="missing.png: cannot read image"):
        build_problem(scene, tmp_path / "missing.png", "kd")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(diffgz.InputFileError, match="junk.png: not a readable PNG"):
        build_problem(scene, tmp_path / "junk.png", "kd")
    # 16-bit PNG: linear v / 65535 (read with every bit: not truncated to 8).
    import png

    image = np.asarray(diffgz.render(scene))
    values = np.round(image * 65535).astype(np.uint16)
    with open(tmp_path / "t16.png", "wb") as f:
        png.Writer(32, 32, greyscale=False, bitdepth=16).write(
            f, values.reshape(32, 32 * 3).tolist()
        )
    np.testing.assert_array_equal(
        fitting.targets.read_target(tmp_path / "t16.png").image, values / 65535
    )
    problem = build_problem(scene, tmp_path / "t16.png", "kd", "kd=0.3")
    assert problem.encodings == ("linear",)
    np.testing.assert_allclose(
        solve(problem, "lm", uncertainty=False).params["material"]["kd"], 0.7, atol=1e-4
    )


def run_cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "fitting", *args],
        capture_output=True,
        text=True,
        cwd=cwd or ROOT,
        timeout=600,
    )


@pytest.mark.slow
def test_cli_fit_writes_the_result(tmp_path, course):
    scene_path, target = (course.scenes / "pot4.cam.p.json"), (course.hw4 / "pot4.cam.p.ppm")
    out = tmp_path / "result.json"
    # test_reference_material_fit's fit, field for field: the command reads its programs back
    p = run_cli(
        "fit",
        str(scene_path),
        "--target",
        str(target),
        "--fit",
        "ka,kd,ks,spec",
        "--init",
        REFERENCE_INIT,
        "--out",
        str(out),
    )
    assert p.returncode == 0, p.stderr
    assert "iter    1" in p.stderr and "std error" in p.stdout
    record = json.loads(out.read_text())
    for key in (
        "params",
        "stderr",
        "loss",
        "iterations",
        "converged",
        "compile_s",
        "wall_s",
        "identifiability",
        "history",
    ):
        assert key in record
    np.testing.assert_allclose(record["params"]["material"]["kd"], 0.7, atol=0.005)
    assert len(record["stderr"]["material"]["kd"]) == 3 and record["converged"] is True
    assert record["history"][0]["iter"] == 0 and {"iter", "time_s", "loss"} <= set(
        record["history"][-1]
    )
    import imageio.v3 as iio

    fitted = iio.imread(tmp_path / "result.render.png")
    from diffgz.images import read_ppm

    reference_8bit = read_ppm(target)
    assert fitted.shape == (256, 256, 3) and np.mean(np.any(fitted != reference_8bit, -1)) < 0.01
    assert iio.imread(tmp_path / "result.residual.png").shape == (256, 256, 3)


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, message, status",
    [
        (["--fit", "kd,shininess"], "unknown parameter 'shininess'", 2),  # a bad argument value
        (["--init", "kd=2"], "--init kd=2 is outside its range", 2),
        # bad input
        (
            ["--target", "{tmp}/small.ppm"],
            "the target is 8x8, the scene renders 256x256",
            1,
        ),
        (["--target", "{tmp}/nothing.ppm"], "nothing.ppm: cannot read image", 1),
        (["--fit", "kd,ks,lights"], "not identifiable together", 2),
    ],
)
def test_cli_bad_input_is_one_line(tmp_path, args, message, status, course):
    (tmp_path / "small.ppm").write_bytes(b"P6 8 8 255\n" + bytes(8 * 8 * 3))
    args = [a.format(tmp=tmp_path) for a in args]
    if "--target" not in args:
        args += ["--target", str(course.hw4 / "pot4.cam.p.ppm")]
    p = run_cli(
        "fit", str(course.scenes / "pot4.cam.p.json"), *args, "--out", str(tmp_path / "r.json")
    )
    assert p.returncode == status, p.stdout + p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and lines[0].startswith("fitting: error:")
    assert not (tmp_path / "r.json").exists()


@pytest.mark.slow
def test_cli_demo_needs_no_files(tmp_path):
    p = run_cli("fit", "--quiet", "--out", str(tmp_path / "demo.json"), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    params = json.loads((tmp_path / "demo.json").read_text())["params"]["material"]
    np.testing.assert_allclose(params["kd"], 0.7, atol=0.005)
    assert abs(params["spec"] - 32) < 0.5


@pytest.mark.slow
def test_an_interrupted_fit_keeps_its_work():
    """Ctrl-C during the iterations returns the last iterate, its history and a message."""
    scene = default_scene(32, 32)
    problem = build_problem(scene, synthetic_target(scene), "kd,spec", "kd=0.3,spec=5")

    def stop_at_three(entry):
        if entry["iter"] == 3:
            raise KeyboardInterrupt

    result = solve(problem, "lm", progress=stop_at_three, uncertainty=False)
    assert result.iterations == 3 and len(result.history) == 4
    assert "interrupted after iteration 3" in result.message and not result.converged
    np.testing.assert_allclose(result.q, result.history[-1]["q"], rtol=1e-6)


TEAPOT_TRUTH = {"kd": 0.7, "ks": 0.3, "spec": 32.0}


@pytest.mark.slow
@pytest.mark.parametrize("fit, init", [("kd", "kd=0.01"), ("kd", "kd=0"), ("kd", "kd=1"), ("ks", "ks=0"),
                                       ("spec", "spec=1"), ("spec", "spec=1000")])  # fmt: skip
def test_a_wrong_fit_never_says_converged(fit, init, reference):
    """The course's teapot image from far starts (issue 13's cases): a fit either reaches the
    truth or reports converged = False, with a reason; kd from 0.01 used to end at kd = 1 and
    say "converged"."""
    scene, target = reference
    problem = build_problem(scene, target, fit, init)
    result = solve(problem, "lm", uncertainty=False)
    value = np.asarray(result.params["material"][fit], float)
    right = np.all(np.abs(value - TEAPOT_TRUTH[fit]) <= 0.01 * TEAPOT_TRUTH[fit])
    assert right or not result.converged, (value, result.message)
    if not result.converged:
        assert result.message.startswith(("not converged", "stopped")), result.message


def test_noise_floor_and_the_bound_check(reference):
    """The quantisation noise of an 8-bit HW4 target is 16 / 4095 / sqrt(12) per channel; a
    component at an edge whose loss falls outwards is named; a float target has no floor."""
    from fitting.solvers import _pushing_out

    scene, target = reference
    problem = build_problem(scene, target, "kd", "kd=0.5")
    assert problem.noise_floor == pytest.approx(16 / 4095 / 12**0.5)
    float_problem = build_problem(scene, np.zeros((256, 256, 3)), "kd", "kd=0.5")
    assert float_problem.noise_floor is None
    spec = problem.spec
    q = np.array([1.0, 0.5, 1e-5])
    # at 1 falling upwards, at 0 downwards
    message = _pushing_out(spec, q, np.array([-1.0, -1.0, 1.0]))
    assert "kd[r] = 1" in message and "kd[b] = 1e-05" in message and "kd[g]" not in message
    assert "falls outwards" in message and "inwards" not in message
    message = _pushing_out(spec, q, np.array([1.0, -1.0, -1.0]))  # the data pull both inwards
    assert "fit is stuck" in message and "outwards" not in message and "kd[g]" not in message
    # none at an edge
    assert _pushing_out(spec, np.array([0.9, 0.5, 0.2]), np.array([-1.0, 1.0, 1.0])) is None


def test_start_points_cover_the_ranges(reference):
    from fitting.solvers import start_points

    scene, target = reference
    problem = build_problem(scene, target, "kd,spec", "kd=0.3,spec=5")
    points = start_points(problem, 9)
    assert len(points) == 9 and np.array_equal(points[0], problem.q0)
    kd_r, spec = np.array([p[0] for p in points[1:]]), np.array([p[3] for p in points[1:]])
    assert np.all((kd_r > 0.05) & (kd_r < 0.95)) and np.all((spec > 1) & (spec < 100))
    # one start in each eighth of the range: stratified
    assert sorted(np.floor((kd_r - 0.05) / 0.9 * 8).astype(int)) == list(range(8))
    assert sorted(np.floor(np.log(spec) / np.log(100) * 8).astype(int)) == list(range(8))


@pytest.mark.slow
def test_cli_wrong_fit_exits_3_and_multistart_finds_the_answer(tmp_path, course):
    """The README's trap (kd from 0.01 ends at kd = 1) exits 3, says why and still writes
    its result; with --starts 4 the best start is the right answer, and it exits 0."""
    scene_file, target = course.scenes / "pot4.cam.p.json", course.hw4 / "pot4.cam.p.ppm"
    common = [str(scene_file), "--target", str(target), "--fit", "kd", "--quiet"]
    p = run_cli("fit", *common, "--init", "kd=0.01", "--out", str(tmp_path / "a.json"))
    assert p.returncode == 3, p.stdout + p.stderr
    assert (
        "NOT CONVERGED" in p.stderr
        and "kd[r] = 1, kd[g] = 1, kd[b] = 1 at the edge of the range" in p.stderr
    )
    assert json.loads((tmp_path / "a.json").read_text())["converged"] is False
    p = run_cli(
        "fit", *common, "--init", "kd=0.01", "--starts", "4", "--out", str(tmp_path / "b.json")
    )
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.count("  start ") == 4 and "<- best" in p.stdout
    np.testing.assert_allclose(
        json.loads((tmp_path / "b.json").read_text())["params"]["material"]["kd"], 0.7, atol=0.005
    )


def test_given_jacobian_is_the_residuals_derivative_in_u():
    """The least-squares solvers' residual (``solvers.given_jacobian``): r and J computed in
    q at u_at (``uncertainty.value_and_jacobian``, as the problem's Jacobian program does)
    give the value and the forward-mode derivatives (jvp, linearize, jacfwd) of the residual
    in u, through elementwise bijectors and the step scale, under jit with the data traced
    (as in a fit's compiled step). Anywhere but at u_at it is NaN."""
    import jax
    import jax.numpy as jnp

    from fitting.solvers import given_jacobian
    from fitting.uncertainty import value_and_jacobian

    def q_of_u(u):  # elementwise, as the bijectors are
        return jnp.concatenate([jnp.exp(u[:1]), jax.nn.sigmoid(u[1:])])

    def dq_du(u):
        return jax.jvp(q_of_u, (u,), (jnp.ones_like(u),))[1]

    def residual(q, b):
        return jnp.concatenate([jnp.sin(q * jnp.array([1.5, 0.5, -2.0])), q[:1] * q[1:] - b])

    b, scale = jnp.array([0.1, 0.2]), jnp.array([2.0, 0.5, 1.0])
    us, du = jnp.array([0.3, -1.2, 2.0]), jnp.array([0.7, -0.4, 1.1])

    def residual_u(x):
        return residual(q_of_u(x / scale), b)

    wrapped = given_jacobian(dq_du)

    @jax.jit
    def both(us, b, scale, du):
        r, J_q = value_and_jacobian(lambda q: residual(q, b), q_of_u(us / scale))
        args = (b, scale, (r, J_q, us))
        return (
            jax.jvp(lambda x: wrapped(x, args), (us,), (du,)),
            jax.jacfwd(wrapped)(us, args),
            jax.vmap(jax.linearize(lambda x: wrapped(x, args), us)[1], out_axes=-1)(jnp.eye(3)),
            wrapped(us + jnp.array([0.0, 1e-3, 0.0]), args),
        )

    (value, tangent), J, J_linear, elsewhere = both(us, b, scale, du)
    want_value, want_tangent = jax.jvp(residual_u, (us,), (du,))
    want_J = jax.jacfwd(residual_u)(us)
    assert J.shape == (5, 3) and not np.allclose(want_J, jax.jacfwd(residual)(q_of_u(us), b))
    np.testing.assert_allclose(value, want_value, rtol=1e-6)
    np.testing.assert_allclose(tangent, want_tangent, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(J, want_J, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(J_linear, want_J, rtol=1e-6, atol=1e-7)
    assert np.all(np.isnan(np.asarray(elsewhere)))
