"""Scenes the package makes itself: Application4's (SPEC.md, "The application scene", from the
constants in ``course.app4``), the built-in default scene and the peers' benchmark sphere.

The default scene is a torus the package generates itself, under Application4's camera,
matrices, lights and material, so that ``diffgz render`` works with no file at all.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .course.app4 import (
    APP4_AMBIENT,
    APP4_BACKGROUND,
    APP4_CAMERA,
    APP4_LIGHTS,
    APP4_MATERIAL,
    APP4_MATRICES,
)
from .scene import Camera, Lights, Mesh, Scene, as_array, make_scene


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
    return make_scene(
        mesh,
        camera=APP4_CAMERA,
        lights=APP4_LIGHTS,
        ambient=APP4_AMBIENT,
        material=APP4_MATERIAL,
        matrices=APP4_MATRICES,
        width=width,
        height=height,
        interp=interp,
        background=APP4_BACKGROUND,
        dtype=dtype,
    )


def default_scene(width=256, height=256, interp="normals", dtype=jnp.float32) -> Scene:
    """The built-in scene: a generated torus under Application4's conventions."""
    positions, normals = torus()
    mesh = Mesh(as_array(positions, dtype), as_array(normals, dtype))
    return application4_scene(mesh, width, height, interp, dtype)


def uv_sphere(n_lat=16, n_lon=32, radius=1.0):
    """A UV sphere at the origin: positions and unit normals, (T, 3, 3) float64 each.

    Vertex (i, j) at theta = pi i / n_lat, phi = 2 pi j / n_lon is (sin theta sin phi,
    cos theta, sin theta cos phi); quad (i, j) gives triangles (a, c, b) (not at the north
    pole) and (b, c, d) (not at the south pole), with a = (i, j), b = (i, j + 1),
    c = (i + 1, j), d = (i + 1, j + 1): 2 n_lon (n_lat - 1) triangles, the poles'
    degenerate ones left out. Normals are the unit positions.
    """
    theta = np.pi * np.arange(n_lat + 1) / n_lat
    phi = 2 * np.pi * np.arange(n_lon + 1) / n_lon
    T, P = np.meshgrid(theta, phi, indexing="ij")
    unit = np.stack([np.sin(T) * np.sin(P), np.cos(T), np.sin(T) * np.cos(P)], -1)
    i, j = np.meshgrid(np.arange(n_lat), np.arange(n_lon), indexing="ij")
    a, b, c, d = (i, j), (i, j + 1), (i + 1, j), (i + 1, j + 1)
    # pairs of triangles, (lat, lon, 2, 3, 3)
    pair = np.stack(
        [
            np.stack([unit[a], unit[c], unit[b]], axis=2),
            np.stack([unit[b], unit[c], unit[d]], axis=2),
        ],
        axis=2,
    )
    keep = np.stack([i > 0, i < n_lat - 1], axis=2)  # quad by quad, (a, c, b) first
    normals = pair[keep]
    return radius * normals, normals


# The peers' benchmark scene (../shared/bench/PEERS.md): lights in world space, towards the
# light, and their colours.
PEERS_LIGHTS = (
    ((1.0, 1.0, 1.0), (0.8, 0.8, 0.8)),
    ((-1.0, 0.5, 0.5), (0.4, 0.3, 0.3)),
    ((0.0, -1.0, 0.3), (0.2, 0.3, 0.4)),
)


def sphere_scene(n_lat=16, n_lon=32, width=256, height=256, dtype=jnp.float32) -> Scene:
    """The peers' benchmark scene: a UV sphere (``uv_sphere``; 16 x 32 is "1k", 960
    triangles, 50 x 100 is "10k", 9,800) seen from (0, 0, 3), Phong, three lights, black
    background. HW4's centre of projection sits 1 / tan(fov / 2) behind the camera, so the
    peers' 45-degree pinhole is matched by the silhouette it gives: FOV 6.60 degrees."""
    from .camera import Xiw

    positions, normals = uv_sphere(n_lat, n_lon)
    f = lambda v: as_array(v, dtype)  # noqa: E731
    camera = Camera(f([0, 0, 3]), f([0, 0, 0]), f([0, 1, 0]), f(6.60))
    to_image = np.asarray(Xiw(camera.position, camera.lookat, camera.worldup))[:3, :3]
    dirs = np.array([d for d, _ in PEERS_LIGHTS]) @ to_image.T
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    lights = Lights(f(dirs), f([c for _, c in PEERS_LIGHTS]))
    material = {"ka": (0.1,) * 3, "kd": (0.7,) * 3, "ks": (0.3,) * 3, "spec": 32.0}
    return make_scene(
        Mesh(f(positions), f(normals)),
        camera=camera,
        lights=lights,
        ambient=(1.0, 1.0, 1.0),
        material=material,
        width=width,
        height=height,
        interp="normals",
        background=(0, 0, 0),
    )
