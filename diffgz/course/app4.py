"""Application4 (the course's HW4 program, SPEC.md "The application scene"): its camera,
matrices, lights, material and background, and the flat colours its ``shade()`` sends.
Numbers only (no JAX): ``presets.application4_scene`` builds the scene from them, and
``course.application4`` replays the program through the Gz API.
"""

from __future__ import annotations

import numpy as np

from ..defaults import DEFAULT_BACKGROUND

# Application4.cpp, the "#if 1" camera block.
APP4_CAMERA = {
    "position": (13.2, -8.7, -14.8),
    "lookat": (0.8, 0.7, 4.5),
    "worldup": (-0.2, 1.0, 0.0),
    "fov": 53.7,
}
# Pushed in this order: scale (with its translation), rotateY, rotateX. Rows as written.
APP4_SCALE = ((3.25, 0, 0, 0), (0, 3.25, 0, -3.25), (0, 0, 3.25, 3.5), (0, 0, 0, 1))
APP4_ROTATE_Y = ((0.866, 0, -0.5, 0), (0, 1, 0, 0), (0.5, 0, 0.866, 0), (0, 0, 0, 1))
APP4_ROTATE_X = ((1, 0, 0, 0), (0, 0.7071, 0.7071, 0), (0, -0.7071, 0.7071, 0), (0, 0, 0, 1))
APP4_MATRICES = (APP4_SCALE, APP4_ROTATE_Y, APP4_ROTATE_X)
APP4_LIGHTS = (
    ((-0.7071, 0.7071, 0.0), (0.5, 0.5, 0.9)),
    ((0.0, -0.7071, -0.7071), (0.9, 0.2, 0.3)),
    ((0.7071, 0.0, -0.7071), (0.2, 0.7, 0.3)),
)
APP4_AMBIENT = (0.3, 0.3, 0.3)
APP4_MATERIAL = {"ka": (0.1,) * 3, "kd": (0.7,) * 3, "ks": (0.3,) * 3, "spec": 32.0}
APP4_BACKGROUND = DEFAULT_BACKGROUND  # Application4 clears the display to it


def application4_flat_colors(model_normals) -> np.ndarray:
    """Application4's ``shade()``: the GZ_RGB_COLOR it sends before each triangle.

    coef = |(0.707, 0.5, 0.5) . N0| clamped to <= 1, colour = coef (0.95, 0.65, 0.88),
    N0 the first vertex's model-space normal.
    """
    n0 = np.asarray(model_normals, np.float32)[:, 0, :]
    coef = np.minimum(np.abs(n0 @ np.array([0.707, 0.5, 0.5], np.float32)), 1)
    return coef[:, None] * np.array([0.95, 0.65, 0.88], np.float32)
