"""Where the course's data are: the one lookup that the tests, the benchmarks, the fitting
report and the notebooks share.

The course's teapot and triangle models, its reference images (``hw4/``) and its renders as
scene files (``scenes/``) are data, not part of the package: they live in a folder named
``shared``. It is looked for in ``$DIFFGZ_SHARED``, then beside the current directory or
any folder above it (``../shared`` from the project root, or from a notebook's folder), then
beside the source checkout this package was imported from. A folder counts only where it
holds ``hw4/pot4.asc`` and ``scenes/``.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV = "DIFFGZ_SHARED"
TEAPOT = "pot4.cam.p"  # the course's Phong teapot: the scene the report, benches and fits use


def _holds_course_data(folder: Path) -> bool:
    return (folder / "hw4" / "pot4.asc").is_file() and (folder / "scenes").is_dir()


def shared_dir() -> Path | None:
    """The course's ``shared`` folder (links resolved, so that one folder reached two ways is
    one path), or None where none is found (see the module)."""
    if os.environ.get(ENV):
        folder = Path(os.environ[ENV]).expanduser().resolve()
        return folder if _holds_course_data(folder) else None
    here = Path.cwd().resolve()
    checkout = Path(__file__).resolve().parents[1]
    for base in (here, *here.parents, checkout.parent):
        if _holds_course_data(base / "shared"):
            return (base / "shared").resolve()
    return None


def where_looked() -> str:
    """Where ``shared_dir`` looks, for a message that says why the data were not found."""
    if os.environ.get(ENV):
        return f"${ENV} = {os.environ[ENV]}"
    checkout = Path(__file__).resolve().parents[1]
    return f"../shared beside {Path.cwd()} or a folder above it, or beside {checkout}"


def course_file(*parts: str) -> Path | None:
    """A file of the course's data, e.g. ``course_file("hw4", "pot4.cam.p.ppm")``; None where
    the data or the file are absent."""
    folder = shared_dir()
    if folder is None or not folder.joinpath(*parts).is_file():
        return None
    return folder.joinpath(*parts)


def scene_file(name: str) -> Path | None:
    """The course's scene file ``scenes/<name>.json``, or None."""
    return course_file("scenes", f"{name}.json")


def teapot_or_torus(size: int | None = None, interp: str | None = None):
    """(scene, description): the course's teapot (``TEAPOT``), or the package's torus
    (``presets.default_scene``) where the course's data are absent; resized to size x size
    and given the interpolation mode where these are given."""
    from .presets import default_scene
    from .scene import load_scene

    path = scene_file(TEAPOT)
    if path is not None:
        scene = load_scene(path)
        name = f"teapot ({TEAPOT}, {scene.mesh.positions.shape[0]} triangles)"
    else:
        scene, name = default_scene(), "built-in torus (no course data found)"
    if size is not None:
        scene = scene.replace(width=size, height=size)
    if interp is not None:
        scene = scene.replace(interp=interp)
    return scene, name
