"""The fittable scene fields: one table. A row names a field, where it sits in the scene file
(and so in the ``Scene`` pytree), its bijector (``bijectors``: range and transform), its
unit and its components. Everything else (``--fit`` names, ``--init`` values, reading
and setting the scene, the result's nested values) is derived from the row, so that adding
a fittable field is adding a row.

A path is the scene file's: ``material.kd``, ``camera.position``, ``ambient``, or
``lights[i].color`` for a field of every light (``light0``, ``light1``, ...; in the pytree,
row i of ``lights.color``).
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
from diffgz.scene import as_array

from . import bijectors as bj


@dataclasses.dataclass(frozen=True)
class FieldType:
    name: str  # the --fit name; per light: the prefix of light0, light1, ...
    path: str  # in the scene file; "{i}" for a light's index
    bijector: bj.Bijector
    unit: str
    components: tuple  # suffixes of the q entries' names
    group: str | None = None  # per light: the --fit name of all of them
    geometry: bool = False  # moves edges: needs the soft mode

    @property
    def per_light(self) -> bool:
        return "{i}" in self.path

    @property
    def size(self) -> int:
        return len(self.components)


RGB = ("[r]", "[g]", "[b]")
XYZ = ("[x]", "[y]", "[z]")

FIELDS = (
    FieldType("ka", "material.ka", bj.UNIT, "", RGB),
    FieldType("kd", "material.kd", bj.UNIT, "", RGB),
    FieldType("ks", "material.ks", bj.UNIT, "", RGB),
    FieldType("spec", "material.spec", bj.LOG, "", ("",)),
    FieldType("ambient", "ambient", bj.COLOUR, "", RGB),
    FieldType("light", "lights[{i}].color", bj.COLOUR, "", RGB, group="lights"),
    FieldType("dir", "lights[{i}].direction", bj.DIRECTION, "radians", (".theta", ".phi"),
              group="directions"),
    FieldType("camera", "camera.position", bj.FREE, "scene units", XYZ, geometry=True),
    FieldType("lookat", "camera.lookat", bj.PLANE, "scene units", ("[u]", "[v]"), geometry=True),
    FieldType("fov", "camera.fov", bj.FOV, "degrees", ("",), geometry=True),
)  # fmt: skip
BY_NAME = {t.name: t for t in FIELDS}


def names_help() -> str:
    """The --fit names, for messages: ka, kd, ..., lights, light<i>, ..."""
    out = []
    for t in FIELDS:
        out += [t.group, f"{t.name}<i>"] if t.per_light else [t.name]
    return ", ".join(out)


@dataclasses.dataclass(frozen=True)
class Field:
    """One fitted field of a scene: its type and, per light, the light's index."""

    type: FieldType
    index: int | None = None

    @property
    def name(self) -> str:
        return self.type.name if self.index is None else f"{self.type.name}{self.index}"

    @property
    def size(self) -> int:
        return self.type.size

    @property
    def components(self) -> tuple:
        return tuple(f"{self.name}{c}" for c in self.type.components)

    @property
    def label(self) -> str:
        """The scene-file path of the field."""
        return self.type.path.format(i=self.index)

    def _where(self) -> tuple[tuple, int | None]:
        """(attribute chain in the Scene pytree, row) of the field."""
        head, _, tail = self.type.path.partition(".")
        if self.type.per_light:  # lights[{i}].color -> scene.lights.color[i]
            return ("lights", tail), self.index
        return (head, tail) if tail else (head,), None

    def value(self, scene) -> np.ndarray:
        """The scene's value (numpy, 1-d): a missing Ks term is 0."""
        chain, row = self._where()
        v = scene
        for attr in chain:
            v = getattr(v, attr)
        if v is None:
            return np.zeros(self.size)
        v = np.asarray(v if row is None else v[row], float)
        return v.reshape(-1)

    def set(self, scene, value):
        """The scene with the field set to value (traceable)."""
        chain, row = self._where()
        parent = scene if len(chain) == 1 else getattr(scene, chain[0])
        current = getattr(parent, chain[-1])
        value = as_array(value, scene.dtype)
        if row is not None:
            value = current.at[row].set(value)
        parent = dataclasses.replace(parent, **{chain[-1]: value})
        return parent if len(chain) == 1 else dataclasses.replace(scene, **{chain[0]: parent})

    def nest(self, out: dict, value, n_lights: int) -> None:
        """Put value where the scene file has the field, in the nested dict out."""
        head, _, tail = self.type.path.partition(".")
        if self.type.per_light:
            lights = out.setdefault("lights", [{} for _ in range(n_lights)])
            lights[self.index][tail] = value
        elif tail:
            out.setdefault(head, {})[tail] = value
        else:
            out[head] = value


def lookup(name: str) -> Field | None:
    """The Field of a --fit name (``kd``, ``light0``), or None for a name that is none."""
    for t in FIELDS:
        if not t.per_light and name == t.name:
            return Field(t)
        if t.per_light and re.fullmatch(rf"{t.name}\d+", name):
            return Field(t, int(name[len(t.name) :]))
    return None


def field(name: str) -> Field:
    """The Field of a --fit name already checked (``params.expand_names``)."""
    f = lookup(name)
    if f is None:
        raise AssertionError(name)
    return f
