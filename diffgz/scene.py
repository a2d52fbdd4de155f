"""The scene: a pytree of the renderer's inputs, and its JSON file format.

A scene file (the format of ../shared/scenes/*.json) is a JSON object:

    width, height   image size, integers in 1..1024                       (required)
    mesh            path of an .asc file, relative to the scene file      (required)
    camera          {position, lookat, worldup: [x, y, z], fov: degrees}  (default: the
                    renderer's default camera)
    matrices        model matrices, 4x4 lists of rows, pushed in order    (default: none)
    lights          [{direction: [x, y, z], color: [r, g, b]}], at most 10 (default: none)
    ambient         ambient light colour [r, g, b]                        (default: 0)
    material        {ka, kd, ks: [r, g, b], spec: number >= 0}            (default: the
                    renderer's Ka 0.1, Kd (0.7, 0.6, 0.5), Ks (0.2, 0.3, 0.4), s 32)
                    an all-zero Ks leaves the specular term out (no power evaluated)
    interp          "flat" | "color" | "normals"                          (default "flat")
    background      12-bit RGB, integers in 0..4095                       (default
                    (2048, 1792, 1536), the references' background)

Numbers are leaves (traced, differentiable); sizes and the interpolation mode are static.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import warnings
from pathlib import Path
from typing import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import camera as cam
from .course.app4 import application4_flat_colors
from .errors import InputFileError, SceneError
from .defaults import DEFAULT_BACKGROUND, INTERP_MODES
from .meshes import MESH_SUFFIXES, load_mesh, mesh_from_arrays

MAX_RES = 1024  # MAXXRES = MAXYRES
MAX_LIGHTS = 10
MATLEVELS = 100  # the matrix stack, the 3 camera matrices included
CAMERA_MATRICES = 3  # Xsp, Xpi, Xiw
DEFAULT_MATERIAL = {"ka": (0.1,) * 3, "kd": (0.7, 0.6, 0.5), "ks": (0.2, 0.3, 0.4), "spec": 32.0}


class Mesh(eqx.Module):
    """Triangles in model space.

    positions: (T, 3, 3) vertex positions; normals: (T, 3, 3) vertex normals.
    colors: (T, 3) or None, the flat colour sent with GZ_RGB_COLOR before each triangle,
    used by flat shading when there is no directional light (HW3 behaviour).
    """

    positions: Float[Array, "t 3 3"]
    normals: Float[Array, "t 3 3"]
    colors: Float[Array, "t 3"] | None = None

    @classmethod
    def from_arrays(cls, vertices, faces, normals=None, dtype=jnp.float32) -> "Mesh":
        """A mesh from vertices (V, 3), faces (F, n >= 3 indices, or a list of polygons:
        fan-triangulated) and per-vertex normals (V, 3); with none, each vertex gets the
        area-weighted normal of the triangles around it (``meshes.area_weighted_normals``)."""
        m = mesh_from_arrays(vertices, faces, normals)
        return cls(as_array(m.positions, dtype), as_array(m.normals, dtype))

    @classmethod
    def load(cls, path, dtype=jnp.float32) -> "Mesh":
        """A mesh from an .asc, .obj or .ply file (``meshes.load_mesh``)."""
        m = load_mesh(path)
        return cls(as_array(m.positions, dtype), as_array(m.normals, dtype))


class Camera(eqx.Module):
    position: Float[Array, "3"]
    lookat: Float[Array, "3"]
    worldup: Float[Array, "3"]
    fov: Float[Array, ""]  # degrees


class Lights(eqx.Module):
    """Directional lights: direction from the surface to the light (image space), colour."""

    direction: Float[Array, "l 3"]
    color: Float[Array, "l 3"]


class Material(eqx.Module):
    """Ka, Kd, Ks (3,) and the specular power s ().

    ks = None is a scene without a specular term: shading evaluates no power at all (a
    structural, static choice). ``material(...)`` makes it so for an all-zero Ks; to fit Ks
    from zero, give it an array.
    """

    ka: Float[Array, "3"]
    kd: Float[Array, "3"]
    ks: Float[Array, "3"] | None
    spec: Float[Array, ""]


def material(ka, kd, ks, spec, dtype=jnp.float32) -> Material:
    """A Material; an all-zero Ks is left out (ks = None), so it costs nothing."""
    ks = None if not np.any(np.asarray(ks)) else as_array(ks, dtype)
    return Material(as_array(ka, dtype), as_array(kd, dtype), ks, as_array(spec, dtype))


class Scene(eqx.Module):
    mesh: Mesh
    matrices: Float[Array, "m 4 4"]
    camera: Camera
    lights: Lights
    ambient: Float[Array, "3"]
    material: Material
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)
    interp: str = eqx.field(static=True)
    background: tuple = eqx.field(static=True)  # 12-bit RGB

    @property
    def dtype(self):
        return self.mesh.positions.dtype

    def replace(self, **fields) -> "Scene":
        """A copy with some fields replaced, static ones (width, height, interp,
        background) included; ``eqx.tree_at`` replaces leaves only."""
        return dataclasses.replace(self, **fields)


def as_array(value, dtype) -> jax.Array:
    """``jnp.asarray(value, dtype)``, converted on the host (numpy) and copied to the device
    (``jax.device_put``) where value is not a JAX array. Outside jit, ``jnp.asarray`` of host
    data runs an XLA program compiled for each shape and dtype (a conversion, or an identity
    ``lax.stage``: tens of milliseconds each, much of a warm command's set-up); numpy and a
    copy run none. The same rounding (to nearest) either way. Traced values and JAX arrays
    go to ``jnp.asarray``."""
    if isinstance(value, jax.Array):
        return jnp.asarray(value, dtype)
    try:
        host = np.asarray(value, dtype=dtype)
    except TypeError:  # a sequence holding tracers
        return jnp.asarray(value, dtype)
    return jax.device_put(host)


def default_camera(dtype=jnp.float32) -> Camera:
    return Camera(
        position=as_array(cam.DEFAULT_POSITION, dtype),
        lookat=as_array(cam.DEFAULT_LOOKAT, dtype),
        worldup=as_array(cam.DEFAULT_WORLDUP, dtype),
        fov=as_array(cam.DEFAULT_FOV, dtype),
    )


_material = material  # the builder's keyword below shadows it


def make_scene(
    mesh: Mesh,
    *,
    camera: Camera | dict | None = None,
    lights: Lights | Sequence = (),
    ambient=(0.0, 0.0, 0.0),
    material: Material | dict | None = None,
    matrices=(),
    width: int = 256,
    height: int = 256,
    interp: str = "flat",
    background: tuple = DEFAULT_BACKGROUND,
    dtype=None,
) -> Scene:
    """The one scene builder, with the defaults of a scene file (``scene_from_dict``) for
    what is not given.

    camera: a Camera or a dict of position, lookat, worldup and fov (degrees); none is the
    Gz default camera. lights: a Lights, or (direction, color) pairs (directions towards the
    light, image space); none is a scene without directional lights. ambient: the ambient
    light's colour. material: a Material (used as it is), or a dict of ka, kd, ks and spec,
    the missing ones from DEFAULT_MATERIAL and an all-zero ks left out (``material``).
    matrices: (M, 4, 4) model matrices, applied after the camera's, none the identity.
    interp: "flat", "color" or "normals". background: 12-bit RGB. dtype: the mesh's by
    default; every number is converted to it. Bad sizes, modes and shapes raise SceneError.
    Unlike a scene file, a flat scene without lights gets no flat colours (Application4's,
    ``course.app4``) unless its mesh has them.
    """
    c = _Check("make_scene")
    # Any size the renderer can draw; MAX_RES is the course's limit for scene files.
    c.integer(width, "width", 1, math.inf)
    c.integer(height, "height", 1, math.inf)
    if interp not in INTERP_MODES:
        c.fail("interp", f"expected one of {', '.join(map(repr, INTERP_MODES))}, got {interp!r}")
    background = tuple(c.integer(v, f"background[{i}]", 0, 4095) for i, v in enumerate(background))
    dtype = mesh.positions.dtype if dtype is None else dtype
    f = lambda v: as_array(v, dtype)  # noqa: E731
    if camera is None:
        camera = default_camera(dtype)
    elif isinstance(camera, dict):
        camera = Camera(*(f(camera[k]) for k in ("position", "lookat", "worldup", "fov")))
    if not isinstance(lights, Lights):
        lights = list(lights)
        lights = Lights(*(f([pair[i] for pair in lights]).reshape(-1, 3) for i in (0, 1)))
    if not isinstance(material, Material):
        m = {**DEFAULT_MATERIAL, **(material or {})}
        material = _material(m["ka"], m["kd"], m["ks"], m["spec"], dtype)
    matrices, ambient = f(matrices), f(ambient)
    if matrices.size % 16 or ambient.shape != (3,) or lights.direction.shape != lights.color.shape:
        c.fail(
            "matrices, ambient or lights",
            f"expected (M, 4, 4) matrices, (3,) ambient and (L, 3) "
            f"lights, got {matrices.shape}, {ambient.shape} and {lights.direction.shape}, "
            f"{lights.color.shape}",
        )
    return Scene(
        mesh=mesh,
        matrices=matrices.reshape(-1, 4, 4),
        camera=camera,
        lights=lights,
        ambient=ambient,
        material=material,
        width=int(width),
        height=int(height),
        interp=interp,
        background=background,
    )


# ---------------------------------------------------------------------------- validation


class _Check:
    """Field checks that name the file and the field's path in their message."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, field: str, reason: str):
        raise SceneError(f"{self.source}: {field}: {reason}")

    def number(self, value, field, lo=-math.inf, hi=math.inf, lo_open=False, hi_open=False):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(field, f"expected a number, got {json.dumps(value)}")
        if not math.isfinite(value):
            self.fail(field, f"expected a finite number, got {value}")
        if value < lo or value > hi or (lo_open and value == lo) or (hi_open and value == hi):
            lo_b, hi_b = "(" if lo_open else "[", ")" if hi_open else "]"
            self.fail(field, f"{value} is outside {lo_b}{lo}, {hi}{hi_b}")
        return float(value)

    def integer(self, value, field, lo, hi):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                self.fail(field, f"expected an integer, got {json.dumps(value, default=repr)}")
        value = int(value)  # a NumPy integer too (make_scene)
        if not lo <= value <= hi:
            self.fail(field, f"{value} is outside {lo}..{hi}")
        return value

    def vector(self, value, field, n=3, lo=-math.inf, hi=math.inf):
        if not isinstance(value, list) or len(value) != n:
            self.fail(field, f"expected a list of {n} numbers, got {json.dumps(value)}")
        return [self.number(v, f"{field}[{i}]", lo, hi) for i, v in enumerate(value)]

    def obj(self, value, field, allowed, required=()):
        if not isinstance(value, dict):
            self.fail(field, f"expected an object, got {json.dumps(value)}")
        unknown = sorted(set(value) - set(allowed))
        if unknown:
            self.fail(field, f"unknown field {unknown[0]!r} (known: {', '.join(allowed)})")
        missing = [k for k in required if k not in value]
        if missing:
            self.fail(field, f"missing field {missing[0]!r}")
        return value


_TOP_FIELDS = (
    "width", "height", "mesh", "camera", "matrices", "lights",
    "ambient", "material", "interp", "background",
)  # fmt: skip


def scene_from_dict(data, base_dir=".", source="<scene>", dtype=jnp.float32) -> Scene:
    """Build a Scene from a parsed scene file; every field is checked (SceneError)."""
    c = _Check(source)
    c.obj(data, "scene", _TOP_FIELDS, required=("width", "height", "mesh"))
    width = c.integer(data["width"], "width", 1, MAX_RES)
    height = c.integer(data["height"], "height", 1, MAX_RES)

    if not isinstance(data["mesh"], str) or not data["mesh"]:
        c.fail(
            "mesh",
            f"expected the path of an .asc, .obj or .ply file, got {json.dumps(data['mesh'])}",
        )
    mesh_path = Path(base_dir) / data["mesh"]
    if mesh_path.suffix.lower() not in MESH_SUFFIXES:
        c.fail("mesh", f"{data['mesh']}: expected an {', '.join(MESH_SUFFIXES)} file")

    if "camera" in data:
        cd = c.obj(
            data["camera"],
            "camera",
            ("position", "lookat", "worldup", "fov"),
            required=("position", "lookat", "worldup", "fov"),
        )
        position = c.vector(cd["position"], "camera.position")
        lookat = c.vector(cd["lookat"], "camera.lookat")
        worldup = c.vector(cd["worldup"], "camera.worldup")
        fov = c.number(cd["fov"], "camera.fov", 0, 180, lo_open=True, hi_open=True)
        view = np.subtract(lookat, position)
        if not np.any(view):
            c.fail("camera", "lookat equals position: the camera looks nowhere")
        if np.linalg.norm(np.cross(view, worldup)) <= 1e-12 * np.linalg.norm(view) * (
            np.linalg.norm(worldup) + 1e-300
        ):
            c.fail("camera.worldup", "is zero or parallel to the view direction")
        camera = Camera(*(as_array(v, dtype) for v in (position, lookat, worldup, fov)))
    else:
        camera = default_camera(dtype)

    matrices = data.get("matrices", [])
    if not isinstance(matrices, list):
        c.fail("matrices", f"expected a list of 4x4 matrices, got {json.dumps(matrices)}")
    if len(matrices) > MATLEVELS - CAMERA_MATRICES:
        c.fail(
            "matrices",
            f"{len(matrices)} matrices overflow the matrix stack of "
            f"{MATLEVELS} ({CAMERA_MATRICES} camera matrices + at most "
            f"{MATLEVELS - CAMERA_MATRICES} model matrices)",
        )
    mats = []
    for k, m in enumerate(matrices):
        if not isinstance(m, list) or len(m) != 4:
            c.fail(f"matrices[{k}]", f"expected 4 rows of 4 numbers, got {json.dumps(m)}")
        mats.append([c.vector(row, f"matrices[{k}][{r}]", 4) for r, row in enumerate(m)])
    matrices = as_array(np.array(mats, np.float64).reshape(-1, 4, 4), dtype)

    lights = data.get("lights", [])
    if not isinstance(lights, list):
        c.fail("lights", f"expected a list of lights, got {json.dumps(lights)}")
    if len(lights) > MAX_LIGHTS:
        c.fail("lights", f"{len(lights)} lights: at most {MAX_LIGHTS} directional lights")
    dirs, cols = [], []
    for k, light in enumerate(lights):
        c.obj(light, f"lights[{k}]", ("direction", "color"), required=("direction", "color"))
        dirs.append(c.vector(light["direction"], f"lights[{k}].direction"))
        cols.append(c.vector(light["color"], f"lights[{k}].color", lo=0))
    lights = Lights(
        direction=as_array(np.array(dirs, np.float64).reshape(-1, 3), dtype),
        color=as_array(np.array(cols, np.float64).reshape(-1, 3), dtype),
    )
    ambient = as_array(c.vector(data.get("ambient", [0, 0, 0]), "ambient", lo=0), dtype)

    md = dict(DEFAULT_MATERIAL)
    md.update(c.obj(data.get("material", {}), "material", ("ka", "kd", "ks", "spec")))
    mat = material(
        ka=c.vector(list(md["ka"]), "material.ka", lo=0),
        kd=c.vector(list(md["kd"]), "material.kd", lo=0),
        ks=c.vector(list(md["ks"]), "material.ks", lo=0),
        spec=c.number(md["spec"], "material.spec", lo=0),
        dtype=dtype,
    )

    interp = data.get("interp", "flat")
    if interp not in INTERP_MODES:
        c.fail(
            "interp",
            f"expected one of {', '.join(map(repr, INTERP_MODES))}, got {json.dumps(interp)}",
        )
    background = data.get("background", list(DEFAULT_BACKGROUND))
    if not isinstance(background, list) or len(background) != 3:
        c.fail("background", f"expected 3 integers in 0..4095, got {json.dumps(background)}")
    background = tuple(c.integer(v, f"background[{i}]", 0, 4095) for i, v in enumerate(background))

    read = load_mesh(mesh_path)
    if read.computed_normals:
        warnings.warn(
            f"{mesh_path}: the mesh has no vertex normals; using area-weighted ones", stacklevel=2
        )
    colors = None
    if interp == "flat" and lights.direction.shape[0] == 0:
        colors = as_array(application4_flat_colors(read.normals), dtype)
    mesh = Mesh(as_array(read.positions, dtype), as_array(read.normals, dtype), colors)
    return make_scene(
        mesh,
        camera=camera,
        lights=lights,
        ambient=ambient,
        material=mat,
        matrices=matrices,
        width=width,
        height=height,
        interp=interp,
        background=background,
    )


def scene_to_dict(scene: Scene, mesh: str) -> dict:
    """The scene file of ``scene`` (``scene_from_dict`` reads it back to the same values),
    with ``mesh`` the path of its mesh file, relative to where the scene file will be."""
    values = lambda a: np.asarray(a, np.float64).tolist()  # noqa: E731
    m, c = scene.material, scene.camera
    return {
        "width": scene.width,
        "height": scene.height,
        "mesh": str(mesh),
        "camera": {
            "position": values(c.position),
            "lookat": values(c.lookat),
            "worldup": values(c.worldup),
            "fov": float(c.fov),
        },
        "matrices": values(scene.matrices),
        "lights": [
            {"direction": d, "color": col}
            for d, col in zip(values(scene.lights.direction), values(scene.lights.color))
        ],
        "ambient": values(scene.ambient),
        "material": {
            "ka": values(m.ka),
            "kd": values(m.kd),
            "ks": values(m.ks),
            "spec": float(m.spec),
        },
        "interp": scene.interp,
        "background": [int(b) for b in scene.background],
    }


def load_scene(path, dtype=jnp.float32) -> Scene:
    """Read and validate a scene file. Raises InputFileError or SceneError, naming the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise InputFileError(path, f"cannot read scene file: {err.strerror or err}") from None
    except UnicodeDecodeError:
        raise InputFileError(path, "not a text file (expected JSON)") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise InputFileError(
            path, f"invalid JSON: {err.msg} (column {err.colno})", line=err.lineno
        ) from None
    return scene_from_dict(data, base_dir=path.parent, source=str(path), dtype=dtype)
