"""diffgz: a differentiable re-implementation of the CSCI 580 Gz renderer (HW4) in JAX.

Pipeline: scene -> transform -> rasterize -> interpolate -> shade -> compose -> display.
"""

from .errors import DiffgzError, GzError, InputFileError, SceneError
from .raster import Fragments, compact
from .render import display, rasterize, render, shade
from .scene import Camera, Lights, Material, Mesh, Scene, load_scene, scene_from_dict

__version__ = "0.1.0"

__all__ = [
    "Camera", "DiffgzError", "Fragments", "compact", "GzError", "InputFileError", "Lights", "Material",
    "Mesh", "Scene", "SceneError", "display", "load_scene", "rasterize", "render",
    "scene_from_dict", "shade",
]  # fmt: skip
