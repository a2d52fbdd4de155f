"""Bad input gets a clear one-line error naming the file (and line), never a traceback."""

from __future__ import annotations

import json
import os

import pytest

from diffgz.asc import parse_asc, read_asc
from diffgz.cli import main
from diffgz.errors import InputFileError, SceneError
from diffgz.scene import load_scene

VERTEX = "0.1 0.2 0.3 0 0 -1 0 0"


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


# ------------------------------------------------------------------------------ .asc


def test_asc_truncated_triangle(tmp_path):
    path = _write(tmp_path, "t.asc", f"triangle\n{VERTEX}\n{VERTEX}\n0.1 0.2\n")
    with pytest.raises(InputFileError) as err:
        read_asc(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}:4: truncated triangle 1") and "18 of its 24" in msg


def test_asc_truncated_before_next_triangle(tmp_path):
    path = _write(tmp_path, "t.asc", f"triangle\n{VERTEX}\n{VERTEX}\ntriangle\n{VERTEX}\n")
    with pytest.raises(
        InputFileError, match=r"t.asc:4: truncated triangle 1: the next triangle's word"
    ):
        read_asc(path)


def test_asc_non_numeric_field_names_line_and_field(tmp_path):
    text = "\r".join(["triangle", VERTEX, "0.1 0.2 oops 0 0 -1 0 0", VERTEX]) + "\r"  # CR only
    path = _write(tmp_path, "t.asc", text)
    with pytest.raises(InputFileError) as err:
        read_asc(path)
    assert str(err.value) == f"{path}:3: triangle 1, vertex 2, field z: 'oops' is not a number"


def test_asc_non_finite_number():
    with pytest.raises(InputFileError, match="<string>:2: .*'nan' is not a finite number"):
        parse_asc(f"triangle\nnan 0 0 0 0 1 0 0\n{VERTEX}\n{VERTEX}\n")


def test_asc_empty_file(tmp_path):
    path = _write(tmp_path, "empty.asc", "  \n")
    with pytest.raises(InputFileError, match=r"empty.asc:1: empty file: no triangles"):
        read_asc(path)


def test_asc_extra_numbers(tmp_path):
    path = _write(tmp_path, "t.asc", f"triangle\n{VERTEX}\n{VERTEX}\n{VERTEX} 9\n")
    with pytest.raises(
        InputFileError, match=r"t.asc:4: expected a triangle word .* found the number '9'"
    ):
        read_asc(path)


def test_asc_missing_file(tmp_path):
    with pytest.raises(InputFileError, match="cannot read mesh file"):
        read_asc(tmp_path / "nope.asc")


def test_asc_parses_the_course_teapot(course):
    mesh = read_asc(course.hw4 / "pot4.asc")
    assert mesh.positions.shape == mesh.normals.shape == (896, 3, 3)
    assert mesh.uvs.shape == (896, 3, 2)
    assert mesh.positions[0, 0].tolist() == [1.4, 2.25, 0.0]


# ---------------------------------------------------------------------------- scenes


def _scene(tmp_path, **fields):
    tri = _write(
        tmp_path, "tri.asc", f"triangle\n{VERTEX}\n0.5 0.2 0.3 0 0 -1 0 0\n0.1 0.6 0.3 0 0 -1 0 0\n"
    )
    data = {"width": 32, "height": 32, "mesh": tri.name}
    data.update(fields)
    data = {k: v for k, v in data.items() if v is not None}
    return _write(tmp_path, "scene.json", json.dumps(data))


def _camera(position=(0, 0, -5), worldup=(0, 1, 0), **more):
    """A camera field looking at the origin (no fov unless given)."""
    fields = {"position": list(position), "lookat": [0, 0, 0], "worldup": list(worldup)}
    return {"camera": {**fields, **more}}


@pytest.mark.parametrize(
    "fields,message",
    [
        ({"width": None}, "scene: missing field 'width'"),
        ({"width": "256"}, 'width: expected an integer, got "256"'),
        ({"height": 0}, "height: 0 is outside 1..1024"),
        ({"width": 1025}, "width: 1025 is outside 1..1024"),
        ({"mesh": 3}, "mesh: expected the path of an .asc, .obj or .ply file"),
        ({"colour": 1}, "scene: unknown field 'colour'"),
        ({"material": {"kd": [0.7, 0.7]}}, r"material.kd: expected a list of 3 numbers"),
        ({"material": {"spec": -1}}, r"material.spec: -1 is outside \[0"),
        ({"material": {"kd": [0.7, "x", 0.7]}}, r'material.kd\[1\]: expected a number, got "x"'),
        ({"lights": [{"direction": [0, 0, -1]}]}, r"lights\[0\]: missing field 'color'"),
        ({"lights": [{"direction": [0, 0, -1], "color": [1, 1, 1]}] * 11}, "11 lights: at most 10"),
        ({"matrices": [[[1, 0, 0, 0]] * 4] * 98}, "98 matrices overflow the matrix stack of 100"),
        ({"matrices": [[[1, 0, 0]] * 4]}, r"matrices\[0\]\[0\]: expected a list of 4 numbers"),
        (_camera(), "camera: missing field 'fov'"),
        (_camera(position=[0, 0, 0], fov=40), "lookat equals position"),
        (_camera(worldup=[0, 0, 1], fov=40), "parallel to the view"),
        (_camera(fov=180), r"camera.fov: 180 is outside \(0, 180\)"),
        ({"interp": "phong"}, "interp: expected one of 'flat', 'color', 'normals', got \"phong\""),
        ({"background": [4096, 0, 0]}, r"background\[0\]: 4096 is outside 0..4095"),
        ({"ambient": [0.3, 0.3]}, "ambient: expected a list of 3 numbers"),
    ],
)
def test_scene_field_errors(tmp_path, fields, message):
    path = _scene(tmp_path, **fields)
    with pytest.raises(SceneError, match=message) as err:
        load_scene(path)
    assert str(err.value).startswith(str(path))
    assert "\n" not in str(err.value)


def test_scene_invalid_json_names_line(tmp_path):
    path = _write(tmp_path, "s.json", '{\n "width": 32,\n "height": 32\n "mesh": "x.asc"\n}')
    with pytest.raises(InputFileError, match=r"s.json:4: invalid JSON: Expecting ',' delimiter"):
        load_scene(path)


def test_scene_missing_mesh_file(tmp_path):
    path = _write(tmp_path, "s.json", json.dumps({"width": 8, "height": 8, "mesh": "gone.asc"}))
    with pytest.raises(InputFileError, match="gone.asc: cannot read mesh file"):
        load_scene(path)


def test_shared_scenes_load(course):
    for path in sorted(course.scenes.glob("*.json")):
        scene = load_scene(path)
        assert scene.width == scene.height == 256
        assert scene.lights.direction.shape == (3, 3)
        assert scene.matrices.shape == (3, 4, 4)


# ------------------------------------------------------------------------------- CLI


def _one_line_error(capsys):
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert err and "\n" not in err and "Traceback" not in err
    return err


def test_cli_unreadable_scene(tmp_path, capsys):
    assert main(["render", str(tmp_path / "missing.json")]) == 1
    assert "missing.json: cannot read scene file" in _one_line_error(capsys)


def test_cli_bad_scene_field(tmp_path, capsys):
    path = _scene(tmp_path, interp="gouraud")
    assert main(["render", str(path), "-o", str(tmp_path / "o.ppm")]) == 1
    assert "interp: expected one of" in _one_line_error(capsys)


@pytest.mark.skipif(
    os.geteuid() == 0, reason="root can write anywhere; covered by the missing-folder case"
)
def test_cli_unwritable_output_permission(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    assert main(["render", "-o", str(locked / "o.png")]) == 1
    assert "cannot write image" in _one_line_error(capsys)


@pytest.mark.slow
def test_cli_unwritable_output(tmp_path, capsys):
    assert main(["render", "-o", str(tmp_path / "no-such-dir" / "o.png")]) == 1
    assert "o.png: cannot write image" in _one_line_error(capsys)


@pytest.mark.slow
def test_cli_unknown_output_format(tmp_path, capsys):
    assert main(["render", "-o", str(tmp_path / "o.jpg")]) == 1
    assert "output must end in .ppm or .png" in _one_line_error(capsys)


def test_cli_bad_argument_is_one_line(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["render", "--interp", "phong"])
    assert exit_.value.code == 2
    assert "invalid choice: 'phong'" in _one_line_error(capsys)


def test_a_scene_of_no_pixels_is_refused():
    import diffgz
    from diffgz.errors import DiffgzError
    from diffgz.presets import default_scene

    scene = default_scene(8, 8)
    for size in ({"width": 0}, {"height": -2}):
        with pytest.raises(DiffgzError, match="must be a positive integer"):
            diffgz.render(scene.replace(**size))
        with pytest.raises(DiffgzError, match="must be a positive integer"):
            diffgz.rasterize(scene.replace(**size), "soft")


def test_a_float_target_in_8_bit_units_is_refused():
    import numpy as np

    from fitting import FitError
    from fitting.targets import decode

    with pytest.raises(FitError, match=r"float values from 0 to 255.*divide 8-bit values by 255"):
        decode(np.tile([0.0, 128.0, 255.0], (4, 4, 1)))
    assert decode(np.full((4, 4, 3), 0.5)).encoding == "float"


@pytest.mark.parametrize("module", ["diffgz", "fitting"])
def test_version(module):
    import subprocess
    import sys

    p = subprocess.run(
        [sys.executable, "-m", module, "--version"], capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 0 and "0.1.0" in p.stdout, p.stdout + p.stderr
