"""The Gz API: Application4 replay, and misuse gets a GzError with its reason."""

from __future__ import annotations

import numpy as np
import pytest

from diffgz.cli import main as cli_main
from diffgz.course import application4, gz
from diffgz.errors import GzError


@pytest.mark.slow
@pytest.mark.parametrize("interp,scene", [("normals", "pot4.cam.p"), ("color", "pot4.cam.g")])
def test_application4_replay_equals_cli_byte_for_byte(interp, scene, tmp_path, course):
    app_out, cli_out = tmp_path / "output.ppm", tmp_path / "cli.ppm"
    assert (
        application4.main(
            ["--asc", str(course.hw4 / "pot4.asc"), "-o", str(app_out), "--interp", interp]
        )
        == 0
    )
    assert cli_main(["render", str(course.scenes / f"{scene}.json"), "-o", str(cli_out)]) == 0
    assert app_out.read_bytes() == cli_out.read_bytes()


@pytest.mark.slow
def test_application4_default_camera_equals_cli(tmp_path, course):
    app_out, cli_out = tmp_path / "output.ppm", tmp_path / "cli.ppm"
    args = ["--asc", str(course.hw4 / "pot4.asc"), "-o", str(app_out), "--default-camera"]
    assert application4.main(args) == 0
    assert cli_main(["render", str(course.scenes / "pot4.p.json"), "-o", str(cli_out)]) == 0
    assert app_out.read_bytes() == cli_out.read_bytes()


def test_application4_bad_asc_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.asc"
    bad.write_text("triangle\n1 2 3 4 5 6 7 8\n1 2 x 4 5 6 7 8\n")
    assert application4.main(["--asc", str(bad), "-o", str(tmp_path / "o.ppm")]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "bad.asc:3" in err and "'x' is not a number" in err


def _begun_render(width=32, height=32):
    display = gz.GzNewDisplay(width, height)
    render = gz.GzNewRender(display)
    assert gz.GzBeginRender(render) == gz.GZ_SUCCESS
    return display, render


def test_framebuffer_is_bgr_of_the_display(tmp_path):
    display, render = _begun_render(8, 8)
    gz.GzInitDisplay(display)
    fb = gz.GzNewFrameBuffer(8, 8)
    gz.GzPutAttribute(render, 1, [gz.GZ_RGB_COLOR], [(1.0, 0.5, 0.25)])
    tri = [[-10, -10, 5], [10, -10, 5], [0, 10, 5]]
    gz.GzPutTriangle(render, 1, [gz.GZ_POSITION], [tri])
    gz.GzFlushDisplay2FrameBuffer(fb, display)
    bgr = np.frombuffer(bytes(fb), np.uint8).reshape(8, 8, 3)
    np.testing.assert_array_equal(bgr[..., ::-1], display.intensity >> 4)
    # The flat colour without lights is the GZ_RGB_COLOR (HW3 behaviour): ctoi then >> 4.
    drawn = ~np.all(display.intensity == display.background, axis=-1)
    assert drawn.sum() > 0
    np.testing.assert_array_equal(display.intensity[drawn][0], [4095, 2047, 1023])


def test_unknown_attribute_token():
    _, render = _begun_render()
    with pytest.raises(GzError, match="unknown token 4242"):
        gz.GzPutAttribute(render, 1, [4242], [(1, 2, 3)])


def test_wrong_value_type_for_token():
    _, render = _begun_render()
    with pytest.raises(GzError, match="GZ_DIFFUSE_COEFFICIENT: expected 3"):
        gz.GzPutAttribute(render, 1, [gz.GZ_DIFFUSE_COEFFICIENT], ["red"])
    with pytest.raises(GzError, match="GZ_INTERPOLATE"):
        gz.GzPutAttribute(render, 1, [gz.GZ_INTERPOLATE], [7])
    with pytest.raises(GzError, match="GZ_DISTRIBUTION_COEFFICIENT"):
        gz.GzPutAttribute(render, 1, [gz.GZ_DISTRIBUTION_COEFFICIENT], [-1.0])
    with pytest.raises(GzError, match="GZ_DIRECTIONAL_LIGHT"):
        gz.GzPutAttribute(render, 1, [gz.GZ_DIRECTIONAL_LIGHT], [(1, 2, 3)])
    with pytest.raises(GzError, match="GZ_POSITION: expected 3 vertices"):
        gz.GzPutTriangle(render, 1, [gz.GZ_POSITION], [[[0, 0, 0], [1, 1, 1]]])
    with pytest.raises(GzError, match="3 attributes but 1 names"):
        gz.GzPutAttribute(render, 3, [gz.GZ_RGB_COLOR], [(1, 1, 1)])


def test_more_than_ten_lights():
    _, render = _begun_render()
    light = gz.GzLight((0, 0, -1), (1, 1, 1))
    gz.GzPutAttribute(render, 10, [gz.GZ_DIRECTIONAL_LIGHT] * 10, [light] * 10)
    with pytest.raises(GzError, match="at most 10 directional lights"):
        gz.GzPutAttribute(render, 1, [gz.GZ_DIRECTIONAL_LIGHT], [light])


def test_matrix_stack_past_100():
    _, render = _begun_render()
    identity = np.eye(4)
    for _ in range(97):  # 3 camera matrices + 97 = MATLEVELS
        gz.GzPushMatrix(render, identity)
    with pytest.raises(GzError, match="matrix stack overflow"):
        gz.GzPushMatrix(render, identity)
    for _ in range(97):
        gz.GzPopMatrix(render)
    with pytest.raises(GzError, match="underflow"):
        gz.GzPopMatrix(render)


def test_display_size_outside_range():
    for size in [(0, 10), (10, 1025), (2.5, 10)]:
        with pytest.raises(GzError, match="1..1024"):
            gz.GzNewDisplay(*size)


def test_state_change_after_first_triangle_is_refused():
    _, render = _begun_render()
    gz.GzPutTriangle(render, 1, [gz.GZ_POSITION], [np.eye(3)])
    with pytest.raises(GzError, match="after the first triangle"):
        gz.GzPushMatrix(render, np.eye(4))
    with pytest.raises(GzError, match="after the first triangle"):
        gz.GzPutAttribute(render, 1, [gz.GZ_DIFFUSE_COEFFICIENT], [(1, 1, 1)])


def test_order_of_calls_is_checked():
    display = gz.GzNewDisplay(8, 8)
    render = gz.GzNewRender(display)
    with pytest.raises(GzError, match="before GzBeginRender"):
        gz.GzPushMatrix(render, np.eye(4))
    with pytest.raises(GzError, match="FOV"):
        gz.GzPutCamera(render, gz.GzCamera([0, 0, -5], [0, 0, 0], [0, 1, 0], 180))
    gz.GzBeginRender(render)
    with pytest.raises(GzError, match="after GzBeginRender"):
        gz.GzPutCamera(render, gz.GzCamera([0, 0, -5], [0, 0, 0], [0, 1, 0], 40))


def test_flush_to_unwritable_path(tmp_path):
    display, _ = _begun_render(4, 4)
    with pytest.raises(GzError, match="cannot write"):
        gz.GzFlushDisplay2File(tmp_path / "missing-dir" / "x.ppm", display)
