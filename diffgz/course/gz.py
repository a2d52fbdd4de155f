"""The course's Gz API (Gz.h, rend.h, disp.h at HW4), as a thin layer over the diffgz core.

Calls keep the course's names, tokens and argument order, so an application reads as in
C (``course/application4.py`` replays Application4 line for line). Python differences:
calls return GZ_SUCCESS or raise :class:`GzError` (with the reason) instead of returning
GZ_FAILURE; ``GzNew*`` return the new object instead of filling a pointer.

Rendering is deferred: GzPutTriangle records the triangle, and the frame is rendered by
the core pipeline (``diffgz.render``) when the display is flushed. So the camera, the
matrix stack, the lights and the material must stay as they are once the first triangle
of a frame is put (the per-triangle GZ_RGB_COLOR may change); changing them raises.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from ..images import ppm_bytes
from ..errors import GzError
from ..pipeline import display as to_display
from ..pipeline import render
from ..scene import (
    CAMERA_MATRICES,
    DEFAULT_BACKGROUND,
    DEFAULT_MATERIAL,
    MATLEVELS,
    MAX_LIGHTS,
    MAX_RES,
    Camera,
    Mesh,
    Scene,
    default_camera,
    make_scene,
    material,
)

GZ_SUCCESS, GZ_FAILURE = 0, 1

GZ_NULL_TOKEN = 0
GZ_POSITION = 1
GZ_NORMAL = 2
GZ_TEXTURE_INDEX = 3
GZ_RGB_COLOR = 99
GZ_INTERPOLATE = 95
GZ_DIRECTIONAL_LIGHT = 79
GZ_AMBIENT_LIGHT = 78
GZ_AMBIENT_COEFFICIENT = 1001
GZ_DIFFUSE_COEFFICIENT = 1002
GZ_SPECULAR_COEFFICIENT = 1003
GZ_DISTRIBUTION_COEFFICIENT = 1004

GZ_FLAT, GZ_COLOR, GZ_NORMALS = 0, 1, 2
_INTERP_NAMES = {GZ_FLAT: "flat", GZ_COLOR: "color", GZ_NORMALS: "normals"}

MAXXRES = MAXYRES = MAX_RES
X, Y, Z = 0, 1, 2
RED, GREEN, BLUE = 0, 1, 2


class GzLight(NamedTuple):
    direction: Any  # 3 floats, from the surface to the light, image space
    color: Any  # 3 floats


@dataclass
class GzCamera:
    position: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    lookat: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    worldup: list = field(default_factory=lambda: [0.0, 1.0, 0.0])
    FOV: float = 35.0


@dataclass
class GzDisplay:
    xres: int
    yres: int
    background: tuple = DEFAULT_BACKGROUND
    intensity: np.ndarray | None = None  # (yres, xres, 3) 12-bit, after a flush
    render: GzRender | None = None  # the renderer drawing into this display


@dataclass
class GzRender:
    display: GzDisplay
    camera: GzCamera | None = None
    begun: bool = False
    matrices: list = field(default_factory=list)  # model matrices above Xsp, Xpi, Xiw
    interp_mode: int = GZ_FLAT
    lights: list = field(default_factory=list)
    ambientlight: GzLight = GzLight((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    Ka: tuple = DEFAULT_MATERIAL["ka"]
    Kd: tuple = DEFAULT_MATERIAL["kd"]
    Ks: tuple = DEFAULT_MATERIAL["ks"]
    spec: float = DEFAULT_MATERIAL["spec"]
    flatcolor: tuple = (0.0, 0.0, 0.0)
    positions: list = field(default_factory=list)
    normals: list = field(default_factory=list)
    flatcolors: list = field(default_factory=list)
    drawn: int = 0  # triangles in the display's image; more were put since when larger


# ------------------------------------------------------------------ value checking


def _floats(value, n, what):
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise GzError(f"{what}: expected {n} numbers, got {value!r}") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise GzError(f"{what}: expected {n} finite numbers, got {value!r}")
    return tuple(float(v) for v in arr)


def _light(value, what) -> GzLight:
    if isinstance(value, GzLight) or (isinstance(value, (tuple, list)) and len(value) == 2):
        direction, color = value
        return GzLight(
            _floats(direction, 3, f"{what} direction"), _floats(color, 3, f"{what} color")
        )
    raise GzError(f"{what}: expected a GzLight (direction, color), got {value!r}")


def _matrix(value, what):
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise GzError(f"{what}: expected a 4x4 GzMatrix, got {value!r}") from None
    if arr.size == 16:
        arr = arr.reshape(4, 4)
    if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
        raise GzError(f"{what}: expected a 4x4 GzMatrix of finite numbers")
    return arr


def _attribute_lists(numAttributes, nameList, valueList, call):
    if isinstance(numAttributes, bool) or not isinstance(numAttributes, int) or numAttributes < 0:
        raise GzError(f"{call}: numAttributes must be a non-negative int, got {numAttributes!r}")
    if len(nameList) < numAttributes or len(valueList) < numAttributes:
        raise GzError(
            f"{call}: {numAttributes} attributes but {len(nameList)} names "
            f"and {len(valueList)} values"
        )
    return list(zip(nameList[:numAttributes], valueList[:numAttributes]))


def _frame_state_fixed(render: GzRender, what: str):
    if render.positions:
        raise GzError(
            f"{what} after the first triangle of the frame: diffgz renders a frame "
            "with one camera, matrix stack, lights and material; flush the display "
            "first"
        )


# ------------------------------------------------------------------------- display


def GzNewFrameBuffer(width: int, height: int) -> bytearray:
    """A frame buffer of width x height BGR bytes (the course's Windows DIB layout)."""
    _check_size(width, height, "GzNewFrameBuffer")
    return bytearray(3 * width * height)


def _check_size(width, height, call):
    for v in (width, height):
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_RES:
            raise GzError(
                f"{call}: display size must be integers in 1..{MAX_RES}, got {width!r} x {height!r}"
            )


def GzNewDisplay(xRes: int, yRes: int) -> GzDisplay:
    _check_size(xRes, yRes, "GzNewDisplay")
    return GzDisplay(xRes, yRes)


def GzGetDisplayParams(display: GzDisplay):
    return display.xres, display.yres


def GzInitDisplay(display: GzDisplay) -> int:
    """Set every pixel to the background (and forget any pending frame)."""
    display.intensity = np.broadcast_to(
        np.asarray(display.background, np.int32), (display.yres, display.xres, 3)
    ).copy()
    if display.render is not None:
        _clear_triangles(display.render)
    return GZ_SUCCESS


def GzFreeDisplay(display: GzDisplay) -> int:
    display.intensity = None
    display.render = None
    return GZ_SUCCESS


def _flush(display: GzDisplay) -> np.ndarray:
    render_ = display.render
    if render_ is not None and render_.positions and render_.drawn != len(render_.positions):
        display.intensity = np.asarray(to_display(render(to_scene(render_))))
        render_.drawn = len(render_.positions)
    if display.intensity is None:
        GzInitDisplay(display)
    return display.intensity


def GzFlushDisplay2File(outfile, display: GzDisplay) -> int:
    """Write the display as the course's PPM to a path or a binary file object."""
    data = ppm_bytes(_flush(display))
    try:
        if hasattr(outfile, "write"):
            outfile.write(data)
        else:
            with open(outfile, "wb") as f:
                f.write(data)
    except (OSError, TypeError) as err:
        raise GzError(f"GzFlushDisplay2File: cannot write {outfile!r}: {err}") from None
    return GZ_SUCCESS


def GzFlushDisplay2FrameBuffer(framebuffer: bytearray, display: GzDisplay) -> int:
    """Copy the display into the frame buffer as 8-bit BGR (``intensity >> 4``)."""
    rgb = (_flush(display) >> 4).astype(np.uint8)
    if len(framebuffer) != rgb.size:
        raise GzError(
            f"GzFlushDisplay2FrameBuffer: frame buffer of {len(framebuffer)} bytes "
            f"for a {display.xres} x {display.yres} display"
        )
    framebuffer[:] = rgb[..., ::-1].tobytes()
    return GZ_SUCCESS


# ------------------------------------------------------------------------ renderer


def GzNewRender(display: GzDisplay) -> GzRender:
    if not isinstance(display, GzDisplay):
        raise GzError(f"GzNewRender: expected a GzDisplay, got {display!r}")
    render_ = GzRender(display)
    display.render = render_
    return render_


def GzFreeRender(render_: GzRender) -> int:
    if render_.display.render is render_:
        render_.display.render = None
    return GZ_SUCCESS


def GzPutCamera(render_: GzRender, camera: GzCamera) -> int:
    """Set the camera; it takes effect at GzBeginRender (which pushes Xsp, Xpi, Xiw)."""
    if render_.begun:
        raise GzError("GzPutCamera after GzBeginRender: the camera matrices are already pushed")
    fov = camera.FOV
    if isinstance(fov, bool) or not isinstance(fov, (int, float)) or not 0 < fov < 180:
        raise GzError(f"GzPutCamera: FOV must be a number of degrees in (0, 180), got {fov!r}")
    position = _floats(camera.position, 3, "GzPutCamera position")
    lookat = _floats(camera.lookat, 3, "GzPutCamera lookat")
    worldup = _floats(camera.worldup, 3, "GzPutCamera worldup")
    if position == lookat:
        raise GzError("GzPutCamera: lookat equals position")
    render_.camera = GzCamera(list(position), list(lookat), list(worldup), float(fov))
    return GZ_SUCCESS


def GzBeginRender(render_: GzRender) -> int:
    """Start a frame: push Xsp, Xpi and Xiw (the default camera unless one was put)."""
    if render_.begun:
        raise GzError("GzBeginRender called twice")
    render_.begun = True
    return GZ_SUCCESS


def GzPushMatrix(render_: GzRender, matrix) -> int:
    if not render_.begun:
        raise GzError("GzPushMatrix before GzBeginRender: the camera matrices come first")
    _frame_state_fixed(render_, "GzPushMatrix")
    if CAMERA_MATRICES + len(render_.matrices) >= MATLEVELS:
        raise GzError(
            f"GzPushMatrix: matrix stack overflow (MATLEVELS = {MATLEVELS}, "
            f"{CAMERA_MATRICES} of them the camera's)"
        )
    render_.matrices.append(_matrix(matrix, "GzPushMatrix"))
    return GZ_SUCCESS


def GzPopMatrix(render_: GzRender) -> int:
    _frame_state_fixed(render_, "GzPopMatrix")
    if not render_.matrices:
        raise GzError("GzPopMatrix: stack underflow (only the camera matrices are left)")
    render_.matrices.pop()
    return GZ_SUCCESS


def GzPutAttribute(render_: GzRender, numAttributes: int, nameList, valueList) -> int:
    """Set renderer state: lights, material, interpolation mode, flat colour."""
    for token, value in _attribute_lists(numAttributes, nameList, valueList, "GzPutAttribute"):
        if token == GZ_RGB_COLOR:
            render_.flatcolor = _floats(value, 3, "GZ_RGB_COLOR")
            continue
        _frame_state_fixed(render_, f"GzPutAttribute(token {token})")
        if token == GZ_DIRECTIONAL_LIGHT:
            if len(render_.lights) >= MAX_LIGHTS:
                raise GzError(f"GZ_DIRECTIONAL_LIGHT: at most {MAX_LIGHTS} directional lights")
            render_.lights.append(_light(value, "GZ_DIRECTIONAL_LIGHT"))
        elif token == GZ_AMBIENT_LIGHT:
            render_.ambientlight = _light(value, "GZ_AMBIENT_LIGHT")
        elif token == GZ_AMBIENT_COEFFICIENT:
            render_.Ka = _floats(value, 3, "GZ_AMBIENT_COEFFICIENT")
        elif token == GZ_DIFFUSE_COEFFICIENT:
            render_.Kd = _floats(value, 3, "GZ_DIFFUSE_COEFFICIENT")
        elif token == GZ_SPECULAR_COEFFICIENT:
            render_.Ks = _floats(value, 3, "GZ_SPECULAR_COEFFICIENT")
        elif token == GZ_DISTRIBUTION_COEFFICIENT:
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value >= 0)
            ):
                raise GzError(f"GZ_DISTRIBUTION_COEFFICIENT: expected a number >= 0, got {value!r}")
            render_.spec = float(value)
        elif token == GZ_INTERPOLATE:
            if value not in _INTERP_NAMES or isinstance(value, bool):
                raise GzError(
                    f"GZ_INTERPOLATE: expected GZ_FLAT (0), GZ_COLOR (1) or "
                    f"GZ_NORMALS (2), got {value!r}"
                )
            render_.interp_mode = int(value)
        else:
            raise GzError(f"GzPutAttribute: unknown token {token!r}")
    return GZ_SUCCESS


def GzPutTriangle(render_: GzRender, numParts: int, nameList, valueList) -> int:
    """Put a triangle: GZ_POSITION (3 model-space vertices), optionally GZ_NORMAL (3 vertex
    normals; without them only the ambient term lights it) and GZ_TEXTURE_INDEX (ignored at
    HW4). It is drawn when the display is flushed."""
    if not render_.begun:
        raise GzError("GzPutTriangle before GzBeginRender")
    parts = dict(_attribute_lists(numParts, nameList, valueList, "GzPutTriangle"))
    for token in parts:
        if token not in (GZ_POSITION, GZ_NORMAL, GZ_TEXTURE_INDEX, GZ_NULL_TOKEN):
            raise GzError(f"GzPutTriangle: unknown token {token!r}")
    if GZ_POSITION not in parts:
        raise GzError("GzPutTriangle: no GZ_POSITION")
    vertices = _vertices(parts[GZ_POSITION], "GZ_POSITION")
    normals = _vertices(parts[GZ_NORMAL], "GZ_NORMAL") if GZ_NORMAL in parts else np.zeros((3, 3))
    render_.positions.append(vertices)
    render_.normals.append(normals)
    render_.flatcolors.append(render_.flatcolor)
    return GZ_SUCCESS


def _vertices(value, what):
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise GzError(f"GzPutTriangle {what}: expected 3 vertices of 3 numbers") from None
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise GzError(
            f"GzPutTriangle {what}: expected 3 vertices of 3 finite numbers, got shape {arr.shape}"
        )
    return arr


def _clear_triangles(render_: GzRender):
    render_.drawn = 0
    render_.positions.clear()
    render_.normals.clear()
    render_.flatcolors.clear()


def to_scene(render_: GzRender, dtype=jnp.float32) -> Scene:
    """The core Scene for the renderer's state and the triangles put so far."""
    f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    if render_.camera is None:
        camera = default_camera(dtype)
    else:
        c = render_.camera
        camera = Camera(f(c.position), f(c.lookat), f(c.worldup), f(c.FOV))
    interp = _INTERP_NAMES[render_.interp_mode]
    colors = None
    if interp == "flat" and not render_.lights:
        colors = f(np.asarray(render_.flatcolors, np.float32))
    mesh = Mesh(f(np.stack(render_.positions)), f(np.stack(render_.normals)), colors)
    return make_scene(
        mesh,
        camera=camera,
        lights=[(light.direction, light.color) for light in render_.lights],
        ambient=render_.ambientlight.color,
        material=material(render_.Ka, render_.Kd, render_.Ks, render_.spec, dtype),
        matrices=np.asarray(render_.matrices, np.float64),
        width=render_.display.xres,
        height=render_.display.yres,
        interp=interp,
        background=render_.display.background,
    )
