"""Every notebook in notebooks/ runs top to bottom (each checks its own results), and the
files that notebook 03's reports write (the quick fitting report, the pose report) are
checked: what the fits reached, and the pose fit's history."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from diffgz import data
from fitting.pose_report import FOV_OFFSET, pose_init
from fitting.report import time_to

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def test_there_are_notebooks():
    assert NOTEBOOKS, "notebooks/ holds no notebook"


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    monkeypatch.setenv("DIFFGZ_REPORT_DIR", str(tmp_path))  # where a notebook's reports write
    nbformat = pytest.importorskip("nbformat", reason="pip install -e '.[dev]' for notebook tests")
    nbclient = pytest.importorskip("nbclient", reason="pip install -e '.[dev]' for notebook tests")
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    )
    client.execute()
    errors = [
        o
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
        if o.output_type == "error"
    ]
    assert not errors
    FILE_CHECKS.get(path.stem, lambda out: None)(tmp_path)


def _pose_report_files(out: Path):
    """Notebook 03 runs issue 11's pose fit (96 px, BFGS through the sigma schedule, the
    bias-correction rounds and the polish, from a camera 0.41 off, a lookat 0.2 off and a
    fov 2 degrees off) and asserts its figures: converged, within 0.01 of the camera and
    lookat, 0.05 degrees of the fov and 5e-3 of the material, each meaningful standard error
    within 3 of the truth. Here: the report's files hold that run's whole history, in order,
    from the start it was given. (This was tests/test_pose_report.py's own fit of the same
    problem, which ran it a second time.)"""
    for name in ("pose_history.csv", "pose_summary.csv", "pose_summary.md"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "pose_error_vs_time.png").stat().st_size > 10_000
    with open(out / "pose_history.csv") as f:
        h = list(csv.DictReader(f))
    with open(out / "pose_summary.csv") as f:
        (row,) = csv.DictReader(f)
    number = ("iter", "time_s", "camera", "lookat", "fov", "material", "x", "y", "z")
    h = [{**r, **{k: float(r[k]) for k in number}} for r in h]
    assert h[0]["iter"] == 0 and h[0]["time_s"] == 0
    assert h[0]["camera"] == pytest.approx(np.sqrt(0.17), rel=1e-4)  # the start
    assert h[0]["material"] < 1e-6 and h[0]["fov"] == pytest.approx(FOV_OFFSET, rel=1e-4)
    scene = data.teapot_or_torus(96)[0]
    np.testing.assert_allclose([h[0][k] for k in "xyz"], pose_init(scene)["camera"], atol=1e-5)
    times = [r["time_s"] for r in h]
    assert times == sorted(times)
    assert len(h) == int(row["iterations"]) + 1 + int(row["polish_moves"])
    for t in (0.1, 0.01):
        written, reached = row[f"time_to_{t:g}"], time_to(h, t, "camera")
        assert written == "" if reached is None else float(written) == reached
    stages = [r["stage"] for r in h]  # the sigma stages 0, 1, ..., the rounds, the polish
    sigma = [int(s) for s in stages if s.isdigit()]
    assert (
        sigma == sorted(sigma) and len(sigma) > 1 and all(s.isdigit() for s in stages[: len(sigma)])
    )
    rest = stages[len(sigma) :]
    assert rest and all(s.startswith("correction ") for s in rest if s != "polish")
    assert rest[-1] == "polish" and rest.index("polish") == len(rest) - rest.count("polish")
    if data.shared_dir() is not None:  # the teapot's fit converges (the notebook's figures)
        assert row["converged"] == "True"
    else:  # the built-in torus's from the same start does not: never "converged" when wrong
        assert row["converged"] == "False" or float(row["final_camera"]) < 0.01
    assert float(row["final_camera"]) == pytest.approx(h[-1]["camera"], rel=1e-6)
    md = (out / "pose_summary.md").read_text()
    assert "| size | solver | t to camera 0.1 s |" in md and md.count("| 96 |") == 1


def _quick_report_files(out: Path):
    """Notebook 03 runs the quick fitting report (``run_report(quick=True)``: 64 px, hard
    and soft, noiseless and 8-bit targets, five solvers each) and shows its figure and table.
    Here: its files, and what the fits reached. (This was tests/test_fitting.py's
    test_report_quick, which ran the report's hard half a second time.)"""
    for name in ("history.csv", "summary.csv", "summary.md", "error_vs_time.png"):
        assert (out / name).stat().st_size > 0, name
    with open(out / "summary.csv") as f:
        summary = list(csv.DictReader(f))
    assert list(summary[0])[2] == "target"  # one name for the target column in both files
    rows = {(r["mode"], r["target"], r["solver"]): r for r in summary}
    assert len(rows) == len(summary) == 20
    # What the fits reach is the teapot's (where the course's data are absent the report
    # fits the built-in torus, another problem).
    for mode in ("hard", "soft") if data.shared_dir() is not None else ():
        for solver in ("lm", "gn", "dogleg", "bfgs"):
            assert rows[(mode, "none", solver)]["time_to_0.0001"] != "", (mode, solver)
            # 8-bit targets: the rounding leaves an error floor above 1e-4 at 64 px, below 1e-2.
            assert 1e-4 < float(rows[(mode, "8-bit", solver)]["final_error"]) < 1e-2, solver
    md = (out / "summary.md").read_text()
    assert "Adam / LM" in md and "| size | mode | target |" in md


def _material_fitting_files(out: Path):
    _quick_report_files(out)
    _pose_report_files(out)


FILE_CHECKS = {"03_material_fitting": _material_fitting_files}
