"""diffgz: a differentiable re-implementation of the CSCI 580 Gz renderer (HW4) in JAX.

Pipeline: scene -> transform -> rasterize -> interpolate -> shade -> compose -> display.

The public names are loaded on first use, so that ``import diffgz`` (and the command lines'
``--help``) does not import JAX until something needs it.
"""

from .errors import DiffgzError, GzError, InputFileError, SceneError
from .lazy import lazy_names

__version__ = "0.1.0"

_WHERE = {
    "Fragments": "raster", "compact": "raster",
    "display": "pipeline", "rasterize": "pipeline", "render": "pipeline", "shade": "pipeline",
    "Camera": "scene", "Lights": "scene", "Material": "scene", "Mesh": "scene", "Scene": "scene",
    "load_scene": "scene", "make_scene": "scene", "scene_from_dict": "scene",
    "compiler_options": "host",
}  # fmt: skip

__all__ = ["DiffgzError", "GzError", "InputFileError", "SceneError", *_WHERE]

__getattr__, __dir__ = lazy_names(__name__, _WHERE)
