"""Acceptance: the CLI's hard renders against the course's reference images."""

from __future__ import annotations

import numpy as np
import pytest

from diffgz.cli import main
from diffgz.images import read_ppm

BACKGROUND_8BIT = (128, 112, 96)
# Pixels allowed to differ by one 8-bit step (the course program's own rounding noise).
ALLOWED = {
    "pot4.cam.p": 15,
    "pot4.cam.g": 20,
    "pot4.p": 60,
    "pot4.g": 60,
    "tri.cam.p": 0,
    "tri.cam.g": 0,
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(ALLOWED))
def test_cli_render_matches_reference(name, tmp_path, capsys, course):
    out = tmp_path / "out.ppm"
    assert main(["render", str(course.scenes / f"{name}.json"), "-o", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    ours = read_ppm(out)
    ref = read_ppm(course.hw4 / f"{name}.ppm")
    assert ours.shape == ref.shape == (256, 256, 3)

    covered_ours = ~np.all(ours == BACKGROUND_8BIT, axis=-1)
    covered_ref = ~np.all(ref == BACKGROUND_8BIT, axis=-1)
    assert covered_ref.sum() > 100
    np.testing.assert_array_equal(covered_ours, covered_ref)

    diff = np.abs(ours.astype(int) - ref.astype(int))
    assert diff.max() <= 1
    n_diff = int(np.any(diff > 0, axis=-1).sum())
    assert n_diff <= ALLOWED[name], f"{name}: {n_diff} pixels differ"


@pytest.mark.slow
def test_ppm_header_is_the_course_format(tmp_path, course):
    out = tmp_path / "tri.ppm"
    assert main(["render", str(course.scenes / "tri.cam.g.json"), "-o", str(out)]) == 0
    data = out.read_bytes()
    assert data.startswith(b"P6 256 256 255\n")
    assert len(data) == len(b"P6 256 256 255\n") + 256 * 256 * 3


@pytest.mark.slow
def test_cli_interp_override_gives_the_gouraud_reference(tmp_path, course):
    p, g = tmp_path / "p.ppm", tmp_path / "g.ppm"
    assert (
        main(["render", str(course.scenes / "pot4.cam.p.json"), "--interp", "color", "-o", str(p)])
        == 0
    )
    assert main(["render", str(course.scenes / "pot4.cam.g.json"), "-o", str(g)]) == 0
    assert p.read_bytes() == g.read_bytes()


def test_cli_default_scene_writes_png(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["render"]) == 0
    out = capsys.readouterr().out
    assert "wrote render.png" in out and "built-in torus scene" in out
    import imageio.v3 as iio

    image = iio.imread(tmp_path / "render.png")
    assert image.shape == (256, 256, 3)
    drawn = ~np.all(image == BACKGROUND_8BIT, axis=-1)
    assert 0.1 < drawn.mean() < 0.9  # the torus is on screen, not filling it
