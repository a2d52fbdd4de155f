"""Application4's scene (SPEC.md, "The application scene") and the built-in default scene.

The default scene is a torus the package generates itself, under Application4's camera,
matrices, lights and material, so that ``diffgz render`` works with no file at all.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .scene import Camera, Lights, Mesh, Scene, material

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
APP4_BACKGROUND = (2048, 1792, 1536)


def torus(major=2.0, minor=0.8, n_major=48, n_minor=24, center=(0.0, 1.5, 0.0)):
    """A torus around the model z axis: positions and unit normals, (T, 3, 3) float64 each.

    2 * n_major * n_minor triangles; each quad of the (u, v) grid is split along a diagonal.
    Normals are the analytic ones (from the tube's centre line to the point).
    """
    u = np.linspace(0, 2 * np.pi, n_major + 1)
    v = np.linspace(0, 2 * np.pi, n_minor + 1)
    U, V = np.meshgrid(u, v, indexing="ij")
    ring = np.stack([np.cos(U), np.sin(U), np.zeros_like(U)], -1)
    normal = np.cos(V)[..., None] * ring + np.sin(V)[..., None] * np.array([0.0, 0.0, 1.0])
    point = major * ring + minor * normal + np.asarray(center)
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    i, j = i.ravel(), j.ravel()
    quads = [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)]
    tris = [(quads[0], quads[1], quads[2]), (quads[0], quads[2], quads[3])]
    positions = np.concatenate(
        [np.stack([point[a, b] for a, b in tri], axis=1) for tri in tris], axis=0
    )
    normals = np.concatenate(
        [np.stack([normal[a, b] for a, b in tri], axis=1) for tri in tris], axis=0
    )
    return positions, normals


def application4_scene(mesh: Mesh, width=256, height=256, interp="normals", dtype=jnp.float32):
    """A Scene with Application4's camera, matrices, lights, ambient light and material."""
    f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return Scene(
        mesh=mesh,
        matrices=f(APP4_MATRICES),
        camera=Camera(*(f(APP4_CAMERA[k]) for k in ("position", "lookat", "worldup", "fov"))),
        lights=Lights(f([d for d, _ in APP4_LIGHTS]), f([c for _, c in APP4_LIGHTS])),
        ambient=f(APP4_AMBIENT),
        material=material(*(APP4_MATERIAL[k] for k in ("ka", "kd", "ks", "spec")), dtype=dtype),
        width=width,
        height=height,
        interp=interp,
        background=APP4_BACKGROUND,
    )


def default_scene(width=256, height=256, interp="normals", dtype=jnp.float32) -> Scene:
    """The built-in scene: a generated torus under Application4's conventions."""
    positions, normals = torus()
    mesh = Mesh(jnp.asarray(positions, dtype), jnp.asarray(normals, dtype))
    return application4_scene(mesh, width, height, interp, dtype)
