"""The ``python -m fitting`` command line.

    python -m fitting fit [SCENE.json] --target IMG [--target IMG2[@SCENE2.json] ...]
        [--fit kd,ks,ka,spec,lights,ambient] [--init kd=0.3,ks=0.8,spec=5]
        [--solver lm|gn|dogleg|bfgs|adam] [--mode hard|soft] [--mask auto|all|foreground]
        [--gauge refuse|fix|report] [--encoding auto|hw4|linear] [--starts N] [--out result.json]
    python -m fitting report [--out DIR] [--quick] [--sizes 64,128]
    python -m fitting report --pose [--out DIR] [--sizes 96,128]   # LM, BFGS, Adam on the pose fit
    python -m fitting stability          # the numerical stability suite and the stiff fits

With no scene, ``fit`` runs the built-in demo: the package's torus scene against its own
8-bit render, from kd=0.3, ks=0.8, ka=0.3, spec=5. --init defaults to the scene's own
values. Errors print one line and exit 1 for bad input (a file), 2 for bad arguments (an
unknown name or a malformed value). A fit that did not converge (stopped at max steps, held
by a bound, an rmse far above the targets' quantisation noise, a degenerate corner) still
writes its result, says why, and exits 3. Beside result.json it writes result.render.png,
result.residual.png and result.scene.json (the input scene with the fitted values).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from diffgz.cli import OneLineParser, common_options, dispatch, package_version
from diffgz.defaults import DEFAULT_GAMMA, DEFAULT_K, DEFAULT_SIGMA

DEMO_INIT = "kd=0.3,ks=0.8,ka=0.3,spec=5"
DEMO_FIT = "ka,kd,ks,spec"
NOT_CONVERGED = 3  # exit status of a fit that ran but did not converge
RESIDUAL_GAIN = 10  # residual image: 0.5 + gain * (render - target), per channel


def _parser():
    parser = OneLineParser(
        prog="python -m fitting", description="Fit diffgz materials and lights to images."
    )
    parser.add_argument(
        "--version", action="version", version=f"fitting (diffgz) {package_version()}"
    )
    commands = parser.add_subparsers(dest="command", parser_class=OneLineParser)
    p = commands.add_parser(
        "fit",
        parents=[common_options()],
        help="fit a scene's material and/or lights to target images",
    )
    p.add_argument("scene", nargs="?", help="scene .json (default: the built-in demo)")
    p.add_argument(
        "--target",
        action="append",
        default=[],
        help="target .ppm/.png; IMG@SCENE.json gives it its own scene (views, lightings)",
    )
    p.add_argument("--fit", default=None, help=f"what to fit (default {DEMO_FIT})")
    p.add_argument(
        "--init",
        default=None,
        help="starting values, e.g. kd=0.3,ks=0.8,spec=5 or kd=0.7/0.6/0.5 (default: the scene's "
        "own values, which a fit to a render of that scene starts at the answer; the demo: "
        f"{DEMO_INIT})",
    )
    p.add_argument("--solver", default="lm", choices=("lm", "gn", "dogleg", "bfgs", "adam"))
    p.add_argument("--mode", default="hard", choices=("hard", "soft"))
    p.add_argument(
        "--mask",
        default="auto",
        choices=("auto", "all", "foreground"),
        help="pixels that count (auto: the foreground, where the geometry is fixed: the background "
        "carries only its 8-bit rounding; all pixels where the camera is fitted)",
    )
    p.add_argument("--gauge", default="refuse", choices=("refuse", "fix", "report"))
    p.add_argument(
        "--encoding",
        default="auto",
        choices=("auto", "hw4", "linear"),
        help="how 8/16-bit targets map to colours (auto: 8-bit = HW4 display, 16-bit = linear)",
    )
    p.add_argument(
        "--sigma", type=float, default=DEFAULT_SIGMA, help="soft mode: coverage blur, pixels"
    )
    p.add_argument(
        "--gamma", type=float, default=DEFAULT_GAMMA, help="soft mode: depth temperature"
    )
    p.add_argument(
        "--schedule",
        default="none",
        help="soft fits that move the camera: sigmas from coarse to fine, each stage starting "
        "from the last, e.g. 0.5,0.25,0.125 (auto: 0.5 px down to 1/32 in steps of sqrt 2, "
        "stopping where the soft model's bias is below the target's noise), then bias-correction "
        "rounds (--correct); the result reports each stage's model bias",
    )
    p.add_argument(
        "--correct",
        type=int,
        default=None,
        metavar="N",
        help="with --schedule: at most N bias-correction rounds after the last stage (at twice "
        "its sigma), fitting the soft model to the target plus its bias against the hard render "
        "(0: none; default fitting.schedule.CORRECT_ROUNDS)",
    )
    p.add_argument(
        "--no-polish",
        action="store_true",
        help="with --schedule: no pattern search on the hard rmse after the bias-correction "
        "rounds (fitting.schedule.polish_hard)",
    )
    p.add_argument(
        "--K",
        type=int,
        default=DEFAULT_K,
        help="soft mode: candidates kept per pixel (a camera fit needs 8 or more)",
    )
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument(
        "--starts",
        type=int,
        default=1,
        help="fit from N starts (--init first, then a Latin hypercube over the ranges); keep the "
        "best",
    )
    p.add_argument("--float64", action="store_true", help="fit in float64 (default float32)")
    p.add_argument(
        "--out", default="result.json", help="result .json; the render and residual go beside it"
    )
    p.add_argument("--quiet", action="store_true", help="no per-iteration progress")
    r = commands.add_parser(
        "report", parents=[common_options()], help="error against run time of every solver and mode"
    )
    r.add_argument("--out", default="report", help="output folder (CSV, plot, table)")
    r.add_argument("--quick", action="store_true", help="64 px only, fewer steps (for tests)")
    r.add_argument(
        "--sizes", default=None, help="comma-separated sizes (default 64,128,256; --pose: 96,128)"
    )
    r.add_argument(
        "--pose",
        action="store_true",
        help="the pose problem instead: LM, BFGS and Adam fitting camera, lookat, fov and the "
        "material through the sigma schedule (fitting/pose_report.py)",
    )
    commands.add_parser(
        "stability",
        parents=[common_options()],
        help="finite values and gradients on stiff and extreme cases; stiff fits",
    )
    return parser


def _fit(args) -> int:
    import jax

    if args.float64:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import diffgz
    from diffgz.images import write_image

    from diffgz.cache import cache_summary

    from .errors import FitArgumentError
    from .problem import build_problem, synthetic_target
    from .schedule import CORRECT_ROUNDS, parse_schedule, solve_schedule
    from .solvers import solve, solve_starts

    dtype = jnp.float64 if args.float64 else jnp.float32
    out = Path(args.out)
    if out.suffix.lower() != ".json":
        raise FitArgumentError(f"--out {out}: expected a .json path")
    if not out.parent.is_dir():
        raise FitArgumentError(f"--out {out}: the folder {out.parent} does not exist")
    if args.starts < 1:
        raise FitArgumentError(f"--starts {args.starts}: expected a positive number of starts")
    if args.K < 1:
        raise FitArgumentError(f"--K {args.K}: expected a positive number of candidates per pixel")
    if args.correct is not None and args.correct < 0:
        raise FitArgumentError(f"--correct {args.correct}: expected 0 or more rounds")
    schedule = parse_schedule(args.schedule)
    t0 = time.perf_counter()
    if args.scene is None:
        from diffgz.presets import default_scene

        if args.target:
            raise FitArgumentError(
                "--target needs a scene file (the built-in demo makes its own target)"
            )
        scene = default_scene(dtype=dtype)
        scenes, targets = [scene], [synthetic_target(scene, quantize=True)]
        fit, init = args.fit or DEMO_FIT, args.init if args.init is not None else DEMO_INIT
        print(
            f"built-in demo: the torus scene against its own 8-bit render, fitting {fit} from "
            f"{init}"
        )
    else:
        if not args.target:
            raise FitArgumentError("give at least one --target image")
        scene = diffgz.load_scene(args.scene, dtype=dtype)
        scenes, targets = [], []
        for t in args.target:
            path, _, own = t.partition("@")
            scenes.append(diffgz.load_scene(own, dtype=dtype) if own else scene)
            targets.append(path)
        fit, init = args.fit or DEMO_FIT, args.init
    problem = build_problem(
        scenes,
        targets,
        fit,
        init,
        mode=args.mode,
        mask=args.mask,
        gauge=args.gauge,
        encoding=args.encoding,
        sigma=args.sigma,
        gamma=args.gamma,
        K=args.K,
    )
    if schedule is not None and not (args.mode == "soft" and problem.spec.moves_geometry()):
        raise FitArgumentError(
            "--schedule needs --mode soft and a fit that moves the camera (camera, lookat, fov)"
        )
    if schedule is not None and args.starts > 1:
        raise FitArgumentError("--schedule and --starts: give one of them")
    for note in problem.spec.notes:
        print(note)
    if problem.mask == "foreground":
        print(
            f"mask: the foreground ({problem.n_residuals // 3} pixels); --mask all counts the "
            "background too"
        )
    print(
        f"fitting {len(problem.q0)} values ({', '.join(problem.spec.names)}) to "
        f"{problem.n_residuals} residuals, {args.solver}, {args.mode} mode, "
        f"{np.dtype(dtype).name}; compiling..."
    )
    t_solve = time.perf_counter()
    if schedule is not None:
        result = solve_schedule(
            problem,
            args.solver,
            schedule,
            max_steps=args.max_steps,
            progress=not args.quiet,
            correct=CORRECT_ROUNDS if args.correct is None else args.correct,
            polish=not args.no_polish,
        )
        runs = [result]
    elif args.starts == 1:
        result = solve(problem, args.solver, max_steps=args.max_steps, progress=not args.quiet)
        runs = [result]
    else:
        result, runs = solve_starts(problem, args.starts, args.solver, max_steps=args.max_steps)
        for k, r in enumerate(runs):
            mark = "  <- best" if r is result else ""
            print(
                f"  start {k}: loss {r.loss:.6e}, rmse {r.rmse:.3e}, "
                f"{'converged' if r.converged else 'not converged'}{mark}"
            )
    t_output = time.perf_counter()
    print(
        f"{result.message}: {result.iterations} iterations, loss {result.loss:.6e}, rmse "
        f"{result.rmse:.3e}"
    )
    print(result.table())
    if result.stages is not None:
        for k, st in enumerate(result.stages):
            print(
                f"  stage {k + 1}: sigma {st['sigma']:g} px, gamma {st['gamma']:.3g}: "
                f"{st['iterations']} iterations, rmse {st['rmse']:.3e}, "
                f"model bias {st['model_bias']:.3e}"
            )
        for c in result.corrections:
            print(
                f"  bias correction {c['round']}: {c['iterations']} iterations, "
                f"hard rmse {c['hard_rmse']:.3e}"
                + (f" (expected {c['expected_rmse']:.3e})" if c["expected_rmse"] else "")
            )
        if result.polish is not None:
            p = result.polish
            print(
                f"  polish: hard rmse {p['from_rmse']:.3e} -> {p['hard_rmse']:.3e} in "
                f"{p['evaluations']} hard renders ({p['moves']} moves, {p['restarts']} restarts, "
                f"{p['time_s']:.1f} s)"
            )
    if result.bias is not None:
        print(result.bias["message"])
    ident = result.identifiability
    print(
        f"identifiability: rank {ident['rank']} of {ident['n_params']}, condition "
        f"{ident['condition']:.3g}"
    )
    for null in ident["null_directions"]:
        print(
            f"  null direction (singular value {null['singular_value']:.2g}): {null['direction']}"
        )
    record = result.to_json()
    stem = out.with_suffix("")
    render_path, residual_path = Path(f"{stem}.render.png"), Path(f"{stem}.residual.png")
    # A scheduled fit's target is a hard image, and its soft stages only a way there: show
    # the hard render at its values (what its bias correction fits).
    hard = result.stages is not None
    image = np.asarray(problem.render(result.q, mode="hard" if hard else None))
    write_image(render_path, np.asarray(diffgz.display(image)))
    residual = np.clip(0.5 + RESIDUAL_GAIN * (image - np.asarray(problem.data.targets[0])), 0, 1)
    write_image(residual_path, np.asarray(diffgz.display(residual)))
    scene_path = _write_scene(Path(f"{stem}.scene.json"), problem, result, scenes[0], args.scene)
    record["images"] = {
        "render": str(render_path),
        "residual": str(residual_path),
        "render_mode": "hard" if hard else problem.mode,
        "residual_encoding": f"0.5 + {RESIDUAL_GAIN} * (render - target)",
    }
    record["scene"] = str(scene_path)
    out.write_text(json.dumps(record, indent=1, allow_nan=False, default=_json_default))
    t_end = time.perf_counter()
    parts = {
        "reading and setting up": t_solve - t0,
        "compiling": sum(r.compile_s for r in runs),
        "iterating": sum(r.wall_s for r in runs),
        "analysing": sum(r.analysis_s for r in runs),
        "writing the results": t_end - t_output,
    }
    print(f"wrote {out}, {render_path}, {residual_path}, {scene_path}")
    print(
        f"{t_end - t0:.1f} s in all: "
        + ", ".join(f"{v:.2f} s {k}" for k, v in parts.items())
        + f"; {cache_summary()}"
    )
    if not result.converged:
        print(f"NOT CONVERGED (exit {NOT_CONVERGED}): {result.message}", file=sys.stderr)
        return NOT_CONVERGED
    return 0


def _write_scene(path: Path, problem, result, scene, scene_file) -> Path:
    """The input scene with the fitted values, as a scene file ``diffgz render`` reads: its
    mesh is the input's (a path relative to the new file) or, for the built-in demo, an
    .asc written beside it. A multi-view fit writes its first view's scene."""
    import os

    import numpy as np

    from diffgz.asc import write_asc
    from diffgz.scene import scene_to_dict

    fitted = problem.spec.apply(scene, np.asarray(result.q, float))  # host values: no eager JAX
    if scene_file is None:
        mesh = write_asc(
            path.with_name(path.name.replace(".scene.json", ".mesh.asc")),
            fitted.mesh.positions,
            fitted.mesh.normals,
        )
    else:
        mesh = Path(scene_file).parent / json.loads(Path(scene_file).read_text())["mesh"]
    relative = os.path.relpath(mesh.resolve(), path.parent.resolve())
    path.write_text(json.dumps(scene_to_dict(fitted, relative), indent=1))
    return path


def _json_default(value):
    import numpy as np

    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.bool_):
        return bool(value)
    raise TypeError(type(value).__name__)


def _report(args) -> int:
    sizes = tuple(int(s) for s in args.sizes.split(",")) if args.sizes else None
    if args.pose:
        from .errors import FitArgumentError
        from .pose_report import run_pose

        if args.quick:
            raise FitArgumentError("--quick is for the material report: give --pose --sizes 96")

        run_pose(args.out, sizes=sizes or (96, 128))
        return 0
    from .report import run_report

    run_report(args.out, quick=args.quick, sizes=sizes)
    return 0


def _run(args) -> int:
    from .errors import FitError

    try:
        if args.command == "stability":
            from .stability import main as stability

            return stability()
        return _fit(args) if args.command == "fit" else _report(args)
    except ValueError as err:  # json's allow_nan, and the like: still one line
        raise FitError(str(err)) from None


def main(argv=None) -> int:
    return dispatch(_parser(), _run, argv, "fitting")


if __name__ == "__main__":
    from diffgz.cli import exit_with

    exit_with(main)
