"""Error against run time: every solver, both modes, several sizes, on a standard problem.

The standard problem: the teapot (pot4.cam.p from the course's data, ``diffgz.data``; the
built-in torus where they are absent) under the HW4 lights, fitting Ka, Kd, Ks and spec
(lights known) from kd=0.3, ks=0.8, ka=0.3, spec=5. Each mode's target is that mode's own
render at the true values (so the true parameters are known exactly), as a float image
("none") or as an HW4 8-bit display ("8-bit": the 12-bit truncation and >> 4, read back as
bin centres); at 256, hard mode, also the course's own image pot4.cam.p.ppm ("course": made
by a program none of us wrote, true values those of its scene file).

Writes DIR/history.csv (every iteration of every run), DIR/summary.csv and DIR/summary.md
(time to 1e-2 and 1e-4 relative parameter error, final error, iterations, compile time)
and DIR/error_vs_time.png. Times are wall-clock seconds after compilation, float32, on the
machine it runs on; compile time is shown apart.
"""

from __future__ import annotations

import csv
from pathlib import Path

from diffgz import data
from diffgz.host import describe
from diffgz.progress import Progress

from .problem import build_problem, synthetic_target
from .solvers import SOLVERS, solve

FIT = "ka,kd,ks,spec"
INIT = "kd=0.3,ks=0.8,ka=0.3,spec=5"
THRESHOLDS = (1e-2, 1e-4)
COURSE_TARGET = ("hw4", f"{data.TEAPOT}.ppm")  # the course's own render of the teapot (256 x 256)


def time_to(history, threshold, key="param_error") -> float | None:
    """Seconds after compilation until the error ``key`` (by default the relative parameter
    error) first reached threshold."""
    for e in history:
        if e[key] <= threshold:
            return e["time_s"]
    return None


def run_one(size, mode, noise, solver, max_steps=None):
    scene, name = data.teapot_or_torus(size)
    if noise == "course":  # the course's own reference image (256 x 256, hard mode)
        target = data.course_file(*COURSE_TARGET)
    else:
        target = synthetic_target(scene, quantize=(noise == "8-bit"), mode=mode)
    problem = build_problem(scene, target, FIT, INIT, mode=mode)
    truth = problem.spec.q_of_scene(scene)
    result = solve(problem, solver, truth=truth, max_steps=max_steps, uncertainty=False)
    return result, name


def run_report(
    out, quick: bool = False, sizes=None, solvers=SOLVERS, modes=("hard", "soft")
) -> dict:
    """Run the grid, write the files, print the summary; returns {"rows", "summary"}."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sizes = sizes or ((64,) if quick else (64, 128, 256))
    noises = ("none", "8-bit")
    steps = {"adam": 1500 if quick else 3000, "bfgs": 200 if quick else 500}
    summary, history_rows = [], []
    machine = describe()
    print(f"fitting report: {FIT} from {INIT}; float32; {machine}")
    scene_name = None
    grid = [
        (size, mode, noise, solver)
        for size in sizes
        for mode in modes
        for noise in noises + (("course",) if _has_course(size, mode) else ())
        for solver in solvers
    ]
    progress = Progress(len(grid), "fits")
    for size, mode, noise, solver in grid:
        result, scene_name = run_one(size, mode, noise, solver, steps.get(solver))
        h = result.history
        row = {
            "size": size,
            "mode": mode,
            "target": noise,
            "solver": solver,
            "compile_s": round(result.compile_s, 3),
            "wall_s": round(result.wall_s, 4),
            "iterations": result.iterations,
            "converged": result.converged,
            "final_error": h[-1]["param_error"],
            "final_rmse": h[-1]["rmse"],
        }
        for t in THRESHOLDS:
            row[f"time_to_{t:g}"] = time_to(h, t)
        summary.append(row)
        for e in h:
            history_rows.append(
                {
                    "size": size,
                    "mode": mode,
                    "target": noise,
                    "solver": solver,
                    **{k: e[k] for k in ("iter", "time_s", "loss", "rmse", "param_error")},
                }
            )
        print(f"{_line(row)}  {progress.step()}", flush=True)
    _write_csv(out / "history.csv", history_rows)
    _write_csv(out / "summary.csv", summary)
    ratios = adam_ratios(summary)
    md = _markdown(summary, ratios, scene_name, machine)
    (out / "summary.md").write_text(md)
    print("\n" + "\n".join(f"Adam / LM time to {r['threshold']:g}: {r['text']}" for r in ratios))
    try:
        plot(history_rows, summary, out / "error_vs_time.png")
    except ImportError:
        print("matplotlib is not installed: no plot (pip install 'diffgz[plot]')")
    print(f"wrote {out}/history.csv, summary.csv, summary.md, error_vs_time.png")
    return {"rows": history_rows, "summary": summary, "ratios": ratios}


def _has_course(size, mode) -> bool:
    return size == 256 and mode == "hard" and data.course_file(*COURSE_TARGET) is not None


def adam_ratios(summary) -> list[dict]:
    """Adam's time to each threshold over LM's, per (size, mode, target) where both reach it."""
    out = []
    for t in THRESHOLDS:
        key = f"time_to_{t:g}"
        parts = []
        for lm in (r for r in summary if r["solver"] == "lm"):
            adam = next(
                (
                    r
                    for r in summary
                    if r["solver"] == "adam"
                    and all(r[k] == lm[k] for k in ("size", "mode", "target"))
                ),
                None,
            )
            if adam is None or lm[key] is None:
                continue
            where = f"{lm['size']} {lm['mode']} {lm['target']}"
            if adam[key] is None:
                parts.append((where, None, lm[key]))
            else:
                parts.append((where, adam[key] / max(lm[key], 1e-9), lm[key]))
        text = "; ".join(
            f"{w}: " + ("Adam never reached it" if r is None else f"{r:.0f}x") for w, r, _ in parts
        )
        out.append({"threshold": t, "ratios": parts, "text": text or "n/a"})
    return out


def _fmt_t(t, digits=3):
    return "not reached" if t is None else f"{t:.{digits}f}"


def _line(row) -> str:
    return (
        f"{row['size']:>4} {row['mode']:<4} {row['target']:<6} {row['solver']:<6} "
        f"err {row['final_error']:.2e} rmse {row['final_rmse']:.2e} it {row['iterations']:>4} "
        f"t(1e-2) {_fmt_t(row['time_to_0.01'])} t(1e-4) {_fmt_t(row['time_to_0.0001'])} "
        f"wall {row['wall_s']:.3f} s compile {row['compile_s']:.2f} s"
    )


def _write_csv(path, rows):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)


def _markdown(summary, ratios, scene_name, machine) -> str:
    lines = [
        f"# Error against run time: {scene_name}, fitting {FIT} from {INIT}",
        "",
        f"float32, {machine}. Seconds after compilation; relative parameter error = max over",
        "components of |q - q_true| / |q_true|.",
        "",
        "| size | mode | target | solver | t to 1e-2 s | t to 1e-4 s | final error | final rmse | "
        "iterations | compile s |",
        "|---:|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in summary:
        lines.append(
            f"| {r['size']} | {r['mode']} | {r['target']} | {r['solver']} | "
            f"{_fmt_t(r['time_to_0.01'])} | {_fmt_t(r['time_to_0.0001'])} | {r['final_error']:.2e} "
            f"| {r['final_rmse']:.2e} | {r['iterations']} | {r['compile_s']:.2f} |"
        )
    lines += ["", *(f"Adam / LM, time to {r['threshold']:g}: {r['text']}" for r in ratios), ""]
    return "\n".join(lines)


def plot(history_rows, summary, path):
    """One panel per (size, target): relative parameter error against wall time after
    compiling, every solver in both modes, each curve from its first iterate; the legend
    beside the panels."""
    import matplotlib
    from matplotlib.figure import Figure  # no pyplot: a notebook's backend stays its own

    sizes = sorted({r["size"] for r in summary})
    targets = [t for t in ("none", "8-bit", "course") if any(r["target"] == t for r in summary)]
    fig = Figure(figsize=(4.2 * len(targets) + 2.5, 3.2 * len(sizes)))
    axes = fig.subplots(len(sizes), len(targets), squeeze=False, sharey=True)
    colors = dict(zip(SOLVERS, matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]))
    for i, size in enumerate(sizes):
        for j, target in enumerate(targets):
            ax = axes[i, j]
            for mode, style in (("hard", "-"), ("soft", "--")):
                for solver in SOLVERS:
                    key = (size, mode, target, solver)
                    h = [
                        e
                        for e in history_rows
                        if (e["size"], e["mode"], e["target"], e["solver"]) == key
                    ]
                    h = [e for e in h if e["iter"] > 0]  # iterate 0 has no time after compiling
                    if h:
                        ax.loglog(
                            [e["time_s"] for e in h],
                            [e["param_error"] for e in h],
                            style,
                            color=colors[solver],
                            label=f"{solver}, {mode}",
                        )
            for t in THRESHOLDS:
                ax.axhline(t, color="grey", lw=0.5)
            ax.set_title(f"{size}x{size}, target: {target}", fontsize=9)
            if j == 0:
                ax.set_ylabel("relative parameter error")
            if i == len(sizes) - 1:
                ax.set_xlabel("seconds after compiling")
            if not ax.lines:
                ax.set_axis_off()
    handles = {}
    for ax in axes.ravel():
        for line in ax.get_lines():
            if not line.get_label().startswith("_"):
                handles.setdefault(line.get_label(), line)
    fig.legend(handles.values(), handles.keys(), loc="center right", fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0, 1 - 2.3 / fig.get_figwidth(), 1))
    fig.savefig(path, dpi=90)
