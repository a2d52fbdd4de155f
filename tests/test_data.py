"""diffgz.data: the one lookup of the course's data (tests, benchmarks, report, notebooks)."""

from __future__ import annotations

from pathlib import Path

import pytest

from diffgz import data

ROOT = Path(__file__).resolve().parents[1]


def test_the_course_data_are_found_from_the_project_and_from_a_notebook_folder(monkeypatch, course):
    shared = course.root
    monkeypatch.delenv(data.ENV, raising=False)
    for cwd in (ROOT, ROOT / "notebooks", shared / "hw4"):
        monkeypatch.chdir(cwd)
        assert data.shared_dir() == shared.resolve(), cwd
    assert data.scene_file(data.TEAPOT) == shared.resolve() / "scenes" / "pot4.cam.p.json"
    assert data.course_file("hw4", "pot4.cam.p.ppm") == shared.resolve() / "hw4" / "pot4.cam.p.ppm"
    assert data.course_file("hw4", "no-such-file.ppm") is None
    scene, name = data.teapot_or_torus(64, "color")
    assert (scene.width, scene.height, scene.interp) == (64, 64, "color")
    assert scene.mesh.positions.shape == (896, 3, 3) and name.startswith("teapot (pot4.cam.p, 896")


def test_the_environment_variable_decides_and_an_empty_one_means_the_torus(monkeypatch, tmp_path):
    shared = data.shared_dir()  # as found before the variable is set (None where absent)
    monkeypatch.setenv(data.ENV, str(tmp_path))
    assert data.shared_dir() is None and data.scene_file(data.TEAPOT) is None
    assert str(tmp_path) in data.where_looked()
    scene, name = data.teapot_or_torus(32)
    assert (scene.width, scene.height) == (32, 32)
    assert scene.mesh.positions.shape == (2304, 3, 3) and name.startswith("built-in torus")
    if shared is not None:
        monkeypatch.setenv(data.ENV, str(shared))
        assert data.shared_dir() == shared.resolve()


@pytest.mark.parametrize("missing", ["hw4/pot4.asc", "scenes"])
def test_a_folder_without_the_models_or_the_scenes_is_not_it(monkeypatch, tmp_path, missing):
    (tmp_path / "shared" / "hw4").mkdir(parents=True)
    (tmp_path / "shared" / "scenes").mkdir()
    (tmp_path / "shared" / "hw4" / "pot4.asc").write_text("")
    target = tmp_path / "shared" / missing
    target.unlink() if target.is_file() else target.rmdir()
    monkeypatch.delenv(data.ENV, raising=False)
    monkeypatch.chdir(tmp_path)
    found = data.shared_dir()
    assert found != tmp_path / "shared"  # it may still find the real one beside the checkout
