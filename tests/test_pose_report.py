"""fitting.pose_report: LM, BFGS and Adam on the pose problem, error against run time.

The pose fit itself (issue 11, item 4: 96 px, BFGS) runs in notebook 03, which asserts its
figures; tests/test_notebooks.py checks the files it writes against its history."""

from __future__ import annotations

import numpy as np
import pytest

from diffgz.presets import default_scene
from fitting.pose_report import (
    CAMERA_OFFSET,
    FOV_OFFSET,
    LOOKAT_OFFSET,
    pose_errors,
    pose_init,
)
from fitting.report import time_to


def _params(position, lookat, fov, kd, ks, spec):
    return {
        "camera": {"position": position, "lookat": lookat, "fov": fov},
        "material": {"kd": kd, "ks": ks, "spec": spec},
    }


def test_the_pose_start_and_its_errors():
    scene = default_scene(24, 24)
    c, m = scene.camera, scene.material
    init = pose_init(scene)
    np.testing.assert_allclose(init["camera"] - np.asarray(c.position), CAMERA_OFFSET, atol=1e-4)
    np.testing.assert_allclose(init["lookat"] - np.asarray(c.lookat), LOOKAT_OFFSET, atol=1e-4)
    assert init["fov"] - float(c.fov) == pytest.approx(FOV_OFFSET, abs=1e-4)
    own = _params(c.position, c.lookat, c.fov, m.kd, m.ks, m.spec)
    assert pose_errors(own, scene) == {"camera": 0.0, "lookat": 0.0, "fov": 0.0, "material": 0.0}
    kd = np.asarray(m.kd) * np.array([1.0, 1.02, 1.0])
    start = _params(init["camera"], init["lookat"], init["fov"], kd, m.ks, float(m.spec) * 0.99)
    e = pose_errors(start, scene)
    assert e["camera"] == pytest.approx(np.sqrt(0.17), rel=1e-6)  # 0.3, 0.2, -0.2
    assert e["lookat"] == pytest.approx(0.2, rel=1e-6)
    assert e["fov"] == pytest.approx(FOV_OFFSET, rel=1e-6)
    assert e["material"] == pytest.approx(0.02, rel=1e-5)  # the largest: kd's green
    history = [{"time_s": t, "camera": c} for t, c in [(0, 0.4), (1, 0.2), (2, 0.05), (3, 0.08)]]
    assert time_to(history, 0.1, "camera") == 2 and time_to(history, 0.01, "camera") is None


def test_the_report_plots_leave_the_caller_s_matplotlib_backend_alone(tmp_path):
    """A notebook that plots after a report keeps its inline figures: the reports draw on a
    Figure of their own, without pyplot, and never switch the backend."""
    matplotlib = pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from fitting import pose_report, report

    before = matplotlib.get_backend()
    matplotlib.use("svg")  # not the Agg that a report used to switch to
    try:
        times = (0.0, 0.5, 1.0, 2.0)
        rows = [{"size": 32, "solver": s, "time_s": t, "camera": 0.4 / (1 + t),
                 "material": 0.1 / (1 + t)} for s in ("lm", "bfgs") for t in times]  # fmt: skip
        pose_report.plot(rows, tmp_path / "pose.png")
        history = [{"size": 32, "mode": "hard", "target": "none", "solver": "lm", "iter": i,
                    "time_s": t, "param_error": 0.1 / (1 + t)}
                   for i, t in enumerate(times)]  # fmt: skip
        report.plot(history, [{"size": 32, "target": "none"}], tmp_path / "report.png")
        assert matplotlib.get_backend() == "svg" and not plt.get_fignums()
    finally:
        matplotlib.use(before)
    for name in ("pose.png", "report.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (tmp_path / name).stat().st_size > 5_000
