"""What is fitted, and how constrained scene values map to unconstrained solver variables.

A fit names scene fields (``--fit kd,ks,spec,lights``); everything else stays at the
scene's value and costs nothing. Three spaces:

    u  unconstrained solver variables (one flat vector)
    q  the statistical coordinates: the scene's own values, except a light direction,
       which is two angles (theta from +z, phi about z, radians) so that it has two
       degrees of freedom; the Jacobian, its SVD and the standard errors are taken in q
    p  the scene's values (a direction is the unit vector of its angles)

    kind       q from u               range of q          fields
    unit       sigmoid(u)             [0, 1]              ka, kd, ks
    colour     softplus(u)            >= 0                light colours, ambient
    log        exp(u)                 > 0                 spec
    fov        180 sigmoid(u)         (0, 180) degrees    camera fov (soft mode)
    free       u                      any                 camera position (soft mode), angles

An init on the boundary of its range (kd = 0, a colour of 0) starts just inside it
(``EDGE``), where the transform's slope is small but not zero; outside it is an error.
"""

from __future__ import annotations

import dataclasses
import math
import re

import jax
import jax.numpy as jnp
import numpy as np

from diffgz.scene import Camera, Lights, Material, Scene

from .errors import FitArgumentError, FitError

CHANNELS = "rgb"
EDGE = 1e-3  # how far inside [0, 1] (or above 0) a boundary init starts
MATERIAL_FIELDS = ("ka", "kd", "ks", "spec")
GEOMETRY_FIELDS = ("camera", "fov")  # need the soft mode: they move edges


@dataclasses.dataclass(frozen=True)
class Field:
    """One fitted scene field: its name, kind, size in u and q, and components' names."""

    name: str  # ka, kd, ks, spec, light0.., dir0.., ambient, camera, fov
    kind: str  # unit, colour, log, fov, free, direction
    size: int  # entries in u and in q
    components: tuple  # names of the q entries

    @property
    def label(self) -> str:
        """The scene-file path of the field."""
        if self.name.startswith("light"):
            return f"lights[{self.name[5:]}].color"
        if self.name.startswith("dir"):
            return f"lights[{self.name[3:]}].direction"
        if self.name in MATERIAL_FIELDS:
            return f"material.{self.name}"
        if self.name == "camera":
            return "camera.position"
        if self.name == "fov":
            return "camera.fov"
        return self.name


def _field(name: str) -> Field:
    if name in ("ka", "kd", "ks"):
        return Field(name, "unit", 3, tuple(f"{name}[{c}]" for c in CHANNELS))
    if name == "spec":
        return Field(name, "log", 1, ("spec",))
    if name == "ambient" or name.startswith("light"):
        return Field(name, "colour", 3, tuple(f"{name}[{c}]" for c in CHANNELS))
    if name.startswith("dir"):
        return Field(name, "direction", 2, (f"{name}.theta", f"{name}.phi"))
    if name == "camera":
        return Field(name, "free", 3, tuple(f"camera[{c}]" for c in "xyz"))
    if name == "fov":
        return Field(name, "fov", 1, ("fov",))
    raise AssertionError(name)


def expand_names(names, n_lights: int) -> list[str]:
    """--fit names to field names: "lights" is every light's colour, "directions" every
    light's direction; unknown names and lights past the scene's are errors."""
    out = []
    for raw in names:
        name = raw.strip()
        if not name:
            continue
        if name == "lights":
            out += [f"light{i}" for i in range(n_lights)]
        elif name == "directions":
            out += [f"dir{i}" for i in range(n_lights)]
        elif m := re.fullmatch(r"(light|dir)(\d+)", name):
            if int(m.group(2)) >= n_lights:
                raise FitArgumentError(f"--fit {name}: the scene has {n_lights} light(s), numbered from 0")
            out.append(name)
        elif name in MATERIAL_FIELDS or name in ("ambient",) + GEOMETRY_FIELDS:
            out.append(name)
        else:
            known = "ka, kd, ks, spec, lights, light<i>, ambient, directions, dir<i>, camera, fov"
            raise FitArgumentError(f"unknown parameter {name!r}: expected one of {known}")
        if name in ("lights", "directions") and n_lights == 0:
            raise FitArgumentError(f"--fit {name}: the scene has no directional light")
    seen = []
    for name in out:  # keep the first of repeats
        if name not in seen:
            seen.append(name)
    return seen


def parse_init(text: str | dict | None) -> dict:
    """"kd=0.3,ks=0.8,spec=5,light1=0.2/0.3/0.4" (or a dict) to {name: float array}.

    A single number applies to every channel; r/g/b as three numbers separated by "/".
    """
    if text is None:
        return {}
    if isinstance(text, dict):
        items = list(text.items())
    else:
        items = []
        for part in text.split(","):
            if not part.strip():
                continue
            if "=" not in part:
                raise FitArgumentError(f"--init {part.strip()!r}: expected name=value (e.g. kd=0.3 or kd=0.7/0.6/0.5)")
            name, value = part.split("=", 1)
            items.append((name.strip(), value.strip()))
    out = {}
    for name, value in items:
        try:
            if isinstance(value, str):
                numbers = [float(v) for v in value.split("/")]
            else:
                numbers = [float(v) for v in np.ravel(np.asarray(value, dtype=float))]
        except ValueError:
            raise FitArgumentError(f"--init {name}={value}: not a number (use 0.3 or 0.7/0.6/0.5)") from None
        if not all(math.isfinite(v) for v in numbers) or len(numbers) not in (1, 2, 3):
            raise FitArgumentError(f"--init {name}={value}: expected 1 or 3 finite numbers")
        out[name] = np.asarray(numbers, dtype=float)
    return out


def _scene_value(scene: Scene, name: str) -> np.ndarray:
    m, lights = scene.material, scene.lights
    if name in ("ka", "kd"):
        return np.asarray(getattr(m, name), float)
    if name == "ks":
        return np.zeros(3) if m.ks is None else np.asarray(m.ks, float)
    if name == "spec":
        return np.asarray([float(m.spec)])
    if name == "ambient":
        return np.asarray(scene.ambient, float)
    if name.startswith("light"):
        return np.asarray(lights.color[int(name[5:])], float)
    if name.startswith("dir"):
        return np.asarray(lights.direction[int(name[3:])], float)
    if name == "camera":
        return np.asarray(scene.camera.position, float)
    if name == "fov":
        return np.asarray([float(scene.camera.fov)])
    raise AssertionError(name)


def _to_q(field: Field, value: np.ndarray) -> np.ndarray:
    """A scene value (or init) to q, checked against its range."""
    label = field.name
    if field.kind == "direction":
        v = np.broadcast_to(value, (3,)) if value.size == 1 else value
        if value.size != 3 or not np.linalg.norm(v) > 0:
            raise FitError(f"{label}: a direction needs 3 numbers, not all 0")
        v = v / np.linalg.norm(v)
        return np.asarray([math.acos(max(-1.0, min(1.0, v[2]))), math.atan2(v[1], v[0])])
    if value.size not in (1, field.size):
        raise FitError(f"{label}: expected 1 or {field.size} numbers, got {value.size}")
    q = np.broadcast_to(value, (field.size,)).astype(float)
    given = _fmt(value)
    if field.kind == "unit" and not np.all((q >= 0) & (q <= 1)):
        raise FitError(f"{label}={given} is outside its range [0, 1]")
    if field.kind == "colour" and not np.all(q >= 0):
        raise FitError(f"{label}={given} is outside its range (colours are >= 0)")
    if field.kind == "log" and not np.all(q > 0):
        raise FitError(f"{label}={given} is outside its range (spec > 0: it is fitted on a log scale)")
    if field.kind == "fov" and not np.all((q > 0) & (q < 180)):
        raise FitError(f"{label}={given} is outside its range (0, 180) degrees")
    return q


def _fmt(q) -> str:
    return "/".join(f"{v:g}" for v in np.ravel(q))


def _q_to_u(kind: str, q: np.ndarray) -> np.ndarray:
    if kind == "unit":
        q = np.clip(q, EDGE, 1 - EDGE)
        return np.log(q) - np.log1p(-q)
    if kind == "colour":
        q = np.maximum(q, EDGE)
        return q + np.log(-np.expm1(-q))  # softplus^-1
    if kind == "log":
        return np.log(q)
    if kind == "fov":
        q = q / 180
        return np.log(q) - np.log1p(-q)
    return q


def _u_to_q(kind: str, u):
    if kind == "unit":
        return jax.nn.sigmoid(u)
    if kind == "colour":
        return jax.nn.softplus(u)
    if kind == "log":
        return jnp.exp(u)
    if kind == "fov":
        return 180 * jax.nn.sigmoid(u)
    return u


def _q_to_p(field: Field, q):
    if field.kind == "direction":
        theta, phi = q[0], q[1]
        return jnp.stack([jnp.sin(theta) * jnp.cos(phi), jnp.sin(theta) * jnp.sin(phi), jnp.cos(theta)])
    return q[0] if field.size == 1 else q


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """The fitted fields, their layout in u and q, and the gauge convention applied."""

    fields: tuple  # of Field
    held: tuple = ()  # field names held fixed by the gauge convention, with why
    notes: tuple = ()

    @property
    def size(self) -> int:
        return sum(f.size for f in self.fields)

    @property
    def components(self) -> list[str]:
        return [c for f in self.fields for c in f.components]

    @property
    def names(self) -> list[str]:
        return [f.name for f in self.fields]

    def _split(self, vector):
        out, i = {}, 0
        for f in self.fields:
            out[f.name] = vector[i : i + f.size]
            i += f.size
        return out

    def q_of_u(self, u):
        return jnp.concatenate([_u_to_q(f.kind, part) for f, part in zip(self.fields, self._split(u).values())])

    def u_of_q(self, q) -> np.ndarray:
        q = np.asarray(q, float)
        return np.concatenate([_q_to_u(f.kind, part) for f, part in zip(self.fields, self._split(q).values())])

    def p_of_q(self, q) -> dict:
        """{field name: scene value} from q (jnp; traceable)."""
        return {f.name: _q_to_p(f, part) for f, part in zip(self.fields, self._split(q).values())}

    def q_of_scene(self, scene: Scene, init: dict | None = None) -> np.ndarray:
        """q at the scene's values, or at ``init`` where given (checked against ranges)."""
        init = init or {}
        parts = []
        for f in self.fields:
            value = init.get(f.name)
            if value is None:
                parts.append(_to_q(f, _scene_value(scene, f.name)))
                continue
            try:
                parts.append(_to_q(f, value))
            except FitError as err:  # an --init value: a bad argument (exit 2)
                raise FitArgumentError(f"--init {err}") from None
        return np.concatenate(parts)

    def apply(self, scene: Scene, q) -> Scene:
        """The scene with the fitted fields set from q (traceable: grad flows to q)."""
        p = self.p_of_q(q)
        dtype = scene.dtype
        m = scene.material

        def get(name, current):
            return jnp.asarray(p[name], dtype) if name in p else current

        material = Material(
            ka=get("ka", m.ka), kd=get("kd", m.kd), ks=get("ks", m.ks), spec=get("spec", m.spec)
        )
        L = scene.lights.color.shape[0]
        color = scene.lights.color
        direction = scene.lights.direction
        if any(f"light{i}" in p for i in range(L)):
            color = jnp.stack([get(f"light{i}", scene.lights.color[i]) for i in range(L)])
        if any(f"dir{i}" in p for i in range(L)):
            direction = jnp.stack([get(f"dir{i}", scene.lights.direction[i]) for i in range(L)])
        c = scene.camera
        camera = Camera(position=get("camera", c.position), lookat=c.lookat, worldup=c.worldup, fov=get("fov", c.fov))
        return scene.replace(
            material=material, lights=Lights(direction=direction, color=color), ambient=get("ambient", scene.ambient),
            camera=camera,
        )  # fmt: skip

    def moves_geometry(self) -> bool:
        return any(f.name in GEOMETRY_FIELDS for f in self.fields)

    def nested(self, values: dict, n_lights: int) -> dict:
        """{field name: numpy value} nested as the scene file: material, lights, ambient, camera."""
        out: dict = {}
        for name, value in values.items():
            if isinstance(value, bool):
                v = value
            else:
                v = np.asarray(value, float)
                v = float(v.reshape(-1)[0]) if v.size == 1 else [float(x) for x in v.reshape(-1)]
            if name in MATERIAL_FIELDS:
                out.setdefault("material", {})[name] = v
            elif name.startswith("light") or name.startswith("dir"):
                lights = out.setdefault("lights", [{} for _ in range(n_lights)])
                key = "color" if name.startswith("light") else "direction"
                lights[int(name[5:] if key == "color" else name[3:])][key] = v
            elif name == "ambient":
                out["ambient"] = v
            elif name in GEOMETRY_FIELDS:
                out.setdefault("camera", {})["position" if name == "camera" else "fov"] = v
        return out


GAUGES = ("refuse", "fix", "report")


def gauge_ambiguities(names: list[str], scene: Scene) -> list[tuple[str, str, str]]:
    """Structural null directions of a request: (what trades, what the "fix" gauge holds, why).

    Per channel c, C_c = Ks_c sum_l I_lc (R.E)^s + Kd_c sum_l I_lc (N.L) + Ka_c Ia_c:
    - every light colour I_l and every coefficient multiplying them (Kd, and Ks where the
      scene has a specular term) free: (Kd, Ks) * a and I_l / a render the same image;
    - Ka and the ambient colour Ia free: only their product is seen.
    """
    L = scene.lights.color.shape[0]
    out = []
    lights = [f"light{i}" for i in range(L)]
    if L and all(n in names for n in lights):
        ks = scene.material.ks
        # A specular term exists where Ks is fitted or is not zero (Ks = 0 renders none).
        has_spec = "ks" in names or (ks is not None and bool(np.any(np.asarray(ks) != 0)))
        kd_free = "kd" in names
        ks_free = "ks" in names or not has_spec
        if kd_free and ks_free:
            coefficients = "(kd, ks)" if has_spec else "kd"
            trades = "kd" + (", ks" if has_spec else "") + " and every light colour"
            out.append((trades, "light0",
                        f"per channel, {coefficients} * a with every light colour / a renders the same image"))  # fmt: skip
    if "ka" in names and "ambient" in names:
        out.append(("ka and ambient", "ambient", "per channel only the product ka * ambient is seen"))
    return out


def make_spec(names, scene: Scene, gauge: str = "refuse", mode: str = "hard") -> ParamSpec:
    """The ParamSpec for --fit names, with the gauge convention:

    refuse  (default) a request with a structural null direction is an error that says
            what to hold fixed;
    fix     hold light 0's colour (for kd/ks against the light colours) and the ambient
            colour (for ka against it) at the scene's values: the others are then
            relative to them;
    report  fit anyway; the identifiability report names the null directions and their
            components get no standard error.
    """
    if gauge not in GAUGES:
        raise FitArgumentError(f"unknown gauge {gauge!r}: expected one of {', '.join(GAUGES)}")
    L = scene.lights.color.shape[0]
    names = expand_names(names, L)
    if not names:
        raise FitArgumentError("nothing to fit: name at least one of ka, kd, ks, spec, lights, ambient")
    moving = [n for n in names if n in GEOMETRY_FIELDS]
    if moving and mode != "soft":
        raise FitArgumentError(f"fitting {', '.join(moving)} moves edges: use --mode soft (hard-mode gradients do not see edges)")
    held, notes = [], []
    for trades, hold, why in gauge_ambiguities(names, scene):
        if gauge == "refuse":
            raise FitArgumentError(
                f"{trades} are not identifiable together ({why}): hold one fixed "
                f"(e.g. leave {hold} out of --fit) or pass --gauge fix (holds {hold} at the scene's value)"
            )
        if gauge == "fix":
            names = [n for n in names if n != hold]
            held.append(hold)
            notes.append(f"gauge: {hold} held at the scene's value ({trades}: {why})")
        else:
            notes.append(f"not identifiable: {trades} ({why})")
    return ParamSpec(fields=tuple(_field(n) for n in names), held=tuple(held), notes=tuple(notes))
