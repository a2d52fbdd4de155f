"""Error against run time on the pose problem: LM, BFGS and Adam through the sigma schedule.

The problem (issue 11): the teapot (pot4.cam.p, ``diffgz.data``; the built-in torus where the
course's data are absent) against its own hard render as an HW4 8-bit display, fitting the
camera position, the lookat, the fov, Kd, Ks and spec in soft mode (K = POSE_K) from a camera
moved by CAMERA_OFFSET (0.41 scene units), a lookat moved by LOOKAT_OFFSET (0.2) and a fov
FOV_OFFSET degrees wide of the truth, the material at the scene's values. Each solver runs
``schedule.solve_schedule`` (the automatic sigma schedule, then bias correction, then the
polish on the hard rmse), with the steps of POSE_STEPS.

The errors, from every iterate's values: the camera position's distance from the truth and
the lookat's (scene units), the fov's (degrees) and the material's (the largest relative
error over Kd, Ks and spec). Writes DIR/pose_history.csv (every iterate: its errors and its
camera position x, y, z), DIR/pose_summary.csv
and DIR/pose_summary.md (time to a camera error of 0.1 and 0.01, the final errors and the
verdict) and DIR/pose_error_vs_time.png. Times are wall-clock seconds after compiling,
float32, on the machine it runs on.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from diffgz import data
from diffgz.host import describe
from diffgz.progress import Progress

from .problem import build_problem, synthetic_target
from .report import _fmt_t, _write_csv, time_to
from .schedule import CORRECT_ROUNDS, STAGE_STEPS, solve_schedule

POSE_FIT = "camera,lookat,fov,kd,ks,spec"
CAMERA_OFFSET = (0.3, 0.2, -0.2)  # scene units (0.41): the README's pose-fit start
LOOKAT_OFFSET = (0.2, 0.0, 0.0)
FOV_OFFSET = 2.0  # degrees
POSE_K = 8
POSE_SOLVERS = ("lm", "bfgs", "adam")
# The most steps (of a stage before the last, of the last stage) per solver: a gradient
# step costs less than an LM step, which solves with the Jacobian.
POSE_STEPS = {"lm": (STAGE_STEPS, 100), "bfgs": (100, 200), "adam": (200, 400)}
CAMERA_THRESHOLDS = (0.1, 0.01)  # scene units
ERRORS = ("camera", "lookat", "fov", "material")


def pose_init(scene) -> dict:
    """The start: the scene's camera moved by the offsets above, rounded to 4 decimals as an
    ``--init`` would be typed (13.5, not float32 13.2 + 0.3: the fits are that sensitive to
    where they start); the material its own."""
    c = scene.camera
    return {
        "camera": np.round(np.asarray(c.position, float) + CAMERA_OFFSET, 4),
        "lookat": np.round(np.asarray(c.lookat, float) + LOOKAT_OFFSET, 4),
        "fov": round(float(c.fov) + FOV_OFFSET, 4),
    }


def pose_errors(params: dict, scene) -> dict:
    """An iterate's values (``FitResult.params``) against the scene's: distances in scene
    units for the camera and lookat, degrees for the fov, the largest relative error over
    Kd, Ks and spec for the material."""
    c, m = scene.camera, scene.material
    pc, pm = params["camera"], params["material"]
    material = max(
        float(np.max(np.abs(np.asarray(pm[k], float) - np.asarray(v, float)) / np.abs(v)))
        for k, v in (("kd", m.kd), ("ks", m.ks), ("spec", m.spec))
    )
    return {
        "camera": float(np.linalg.norm(np.asarray(pc["position"]) - np.asarray(c.position))),
        "lookat": float(np.linalg.norm(np.asarray(pc["lookat"]) - np.asarray(c.lookat))),
        "fov": abs(float(pc["fov"]) - float(c.fov)),
        "material": material,
    }


def run_pose(
    out, sizes=(96, 128), solvers=POSE_SOLVERS, steps=None, correct=CORRECT_ROUNDS
) -> dict:
    """Fit the pose problem at each size with each solver; write the files, print the
    summary; returns {"rows", "summary"}. ``steps``: {solver: (stage, last)} over
    POSE_STEPS; ``correct``: the most bias-correction rounds."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    steps = {**POSE_STEPS, **(steps or {})}
    machine = describe()
    print(
        f"fitting report, pose: {POSE_FIT}, camera {np.linalg.norm(CAMERA_OFFSET):.2f} off, "
        f"lookat {np.linalg.norm(LOOKAT_OFFSET):.2f} off, fov {FOV_OFFSET:g} degrees off; "
        f"soft, K {POSE_K}, sigma schedule, bias correction and polish; float32; {machine}"
    )
    grid = [(size, solver) for size in sizes for solver in solvers]
    progress = Progress(len(grid), "fits")
    summary, rows, name = [], [], None
    for size, solver in grid:
        scene, name = data.teapot_or_torus(size)
        target = synthetic_target(scene, quantize=True)
        problem = build_problem(scene, target, POSE_FIT, pose_init(scene), mode="soft", K=POSE_K)
        stage, last = steps[solver]
        result = solve_schedule(problem, solver, max_steps=last, stage_steps=stage, correct=correct)
        history = [
            {
                "size": size,
                "solver": solver,
                "iter": e["iter"],
                "stage": e.get("stage", 0),
                "time_s": e["time_s"],
                "rmse": e["rmse"],
                **pose_errors(e["params"], scene),
                **dict(zip(("x", "y", "z"), e["params"]["camera"]["position"])),
            }
            for e in result.history
        ]
        final = pose_errors(result.params, scene)
        truth = problem.spec.q_of_scene(scene)
        meaningful = np.asarray(result.q_meaningful, bool)
        off = np.abs(np.asarray(result.q, float) - truth) / np.asarray(result.q_stderr, float)
        row = {
            "size": size,
            "solver": solver,
            "compile_s": round(result.compile_s, 2),
            "wall_s": round(result.wall_s, 2),
            "iterations": result.iterations,
            "converged": result.converged,
            **{f"final_{k}": final[k] for k in ERRORS},
            "final_rmse": result.rmse,
            "meaningful": int(meaningful.sum()),  # standard errors called meaningful
            "covered": bool(np.all(off[meaningful] <= 3)),  # and each covers the truth at 3 se
            "polish_moves": result.polish["moves"] if result.polish else 0,
            **{f"time_to_{t:g}": time_to(history, t, "camera") for t in CAMERA_THRESHOLDS},
            "message": result.message,
        }
        summary.append(row)
        rows += history
        print(f"{_line(row)}  {progress.step()}", flush=True)
    _write_csv(out / "pose_history.csv", rows)
    _write_csv(out / "pose_summary.csv", summary)
    (out / "pose_summary.md").write_text(_markdown(summary, name, machine))
    try:
        plot(rows, out / "pose_error_vs_time.png")
    except ImportError:
        print("matplotlib is not installed: no plot (pip install 'diffgz[plot]')")
    print(
        f"wrote {out}/pose_history.csv, pose_summary.csv, pose_summary.md, pose_error_vs_time.png"
    )
    return {"rows": rows, "summary": summary}


def _line(row) -> str:
    return (
        f"{row['size']:>4} {row['solver']:<5} camera {row['final_camera']:.2e} "
        f"lookat {row['final_lookat']:.1e} fov {row['final_fov']:.1e} "
        f"material {row['final_material']:.1e} rmse {row['final_rmse']:.2e} "
        f"it {row['iterations']:>4} t(0.1) {_fmt_t(row['time_to_0.1'], 1)} "
        f"t(0.01) {_fmt_t(row['time_to_0.01'], 1)} wall {row['wall_s']:.1f} s "
        f"compile {row['compile_s']:.1f} s {'converged' if row['converged'] else 'not converged'}"
    )


def _markdown(summary, scene_name, machine) -> str:
    lines = [
        f"# Error against run time, pose: {scene_name}, fitting {POSE_FIT}",
        "",
        f"Soft mode, K {POSE_K}, against the scene's own hard render as an 8-bit display; from a",
        (
            f"camera {np.linalg.norm(CAMERA_OFFSET):.2f} off, a lookat "
            f"{np.linalg.norm(LOOKAT_OFFSET):.2f} off and a fov {FOV_OFFSET:g} degrees off. "
            f"float32, {machine}. Seconds after compiling; camera and lookat errors in scene "
            "units, fov in degrees, material the largest relative error over Kd, Ks and spec; "
            "error bars: the standard errors called meaningful, and whether each covers the "
            "truth at 3 of them."
        ),
        "",
        (
            "| size | solver | t to camera 0.1 s | t to camera 0.01 s | camera | lookat | fov | "
            "material | hard rmse | iterations | wall s | compile s | verdict | error bars |"
        ),
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in summary:
        verdict = "converged" if r["converged"] else "not converged"
        bars = (
            "none meaningful"
            if not r["meaningful"]
            else f"{r['meaningful']} meaningful, "
            + ("each within 3 of the truth" if r["covered"] else "not all within 3 of the truth")
        )
        lines.append(
            f"| {r['size']} | {r['solver']} | {_fmt_t(r['time_to_0.1'], 1)} | "
            f"{_fmt_t(r['time_to_0.01'], 1)} | {r['final_camera']:.2e} | {r['final_lookat']:.1e} | "
            f"{r['final_fov']:.1e} | {r['final_material']:.1e} | {r['final_rmse']:.2e} | "
            f"{r['iterations']} | {r['wall_s']:.1f} | {r['compile_s']:.1f} | {verdict} | "
            f"{bars} |"
        )
    lines.append("")
    return "\n".join(lines)


def plot(rows, path):
    """Per size, the camera error and the material error against wall time after compiling,
    one curve a solver (iterate 0, at time 0, left out of the log axis)."""
    from matplotlib.figure import Figure  # no pyplot: a notebook's backend stays its own

    sizes = sorted({r["size"] for r in rows})
    fig = Figure(figsize=(10, 3.4 * len(sizes)))
    axes = fig.subplots(len(sizes), 2, squeeze=False)
    for i, size in enumerate(sizes):
        for j, (key, label) in enumerate(
            (("camera", "camera position error (scene units)"), ("material", "material error"))
        ):
            ax = axes[i, j]
            for solver in POSE_SOLVERS:
                h = [r for r in rows if r["size"] == size and r["solver"] == solver]
                h = [r for r in h if r["time_s"] > 0]
                if h:
                    ax.loglog([r["time_s"] for r in h], [r[key] for r in h], label=solver)
            if key == "camera":
                for t in CAMERA_THRESHOLDS:
                    ax.axhline(t, color="grey", lw=0.5)
            ax.set_title(f"{size}x{size}: {label}", fontsize=9)
            ax.set_xlabel("seconds after compiling")
            ax.legend(fontsize=8, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
