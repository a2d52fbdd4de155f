"""What is fitted, and how constrained scene values map to unconstrained solver variables.

A fit names scene fields (``--fit kd,ks,spec,lights``); everything else stays at the
scene's value and costs nothing. The fields, their scene paths and ranges are one table
(``fields.FIELDS``); their transforms are ``bijectors``. Three spaces:

    u  unconstrained solver variables (one flat vector)
    q  the statistical coordinates: the scene's own values, except a light direction,
       which is two angles (theta from +z, phi about z, radians), and the lookat, which is
       two offsets in the plane through the scene's lookat across its line of sight, so
       that each has the two degrees of freedom the image sees; the Jacobian, its SVD and
       the standard errors are taken in q
    p  the scene's values (a direction is the unit vector of its angles, a lookat the
       point of its offsets: ``bijectors.plane_point``)
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types

import jax
import jax.numpy as jnp
import numpy as np

from diffgz.scene import Scene

from . import bijectors as bj
from .errors import FitArgumentError, FitError
from .fields import FIELDS, Field, field, lookup, names_help


def expand_names(names, n_lights: int) -> list[str]:
    """--fit names to field names: a per-light field's group ("lights", "directions") is
    that field of every light; unknown names and lights past the scene's are errors."""
    out = []
    for raw in names:
        name = raw.strip()
        if not name:
            continue
        group = next((t for t in FIELDS if t.per_light and name == t.group), None)
        if group is not None:
            if n_lights == 0:
                raise FitArgumentError(f"--fit {name}: the scene has no directional light")
            out += [f"{group.name}{i}" for i in range(n_lights)]
            continue
        f = lookup(name)
        if f is None:
            raise FitArgumentError(f"unknown parameter {name!r}: expected one of {names_help()}")
        if f.index is not None and f.index >= n_lights:
            raise FitArgumentError(
                f"--fit {name}: the scene has {n_lights} light(s), numbered from 0"
            )
        out.append(name)
    seen = []
    for name in out:  # keep the first of repeats
        if name not in seen:
            seen.append(name)
    return seen


def parse_init(text: str | dict | None) -> dict:
    """ "kd=0.3,ks=0.8,spec=5,light1=0.2/0.3/0.4" (or a dict) to {name: float array}.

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
                raise FitArgumentError(
                    f"--init {part.strip()!r}: expected name=value (e.g. kd=0.3 or kd=0.7/0.6/0.5)"
                )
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
            raise FitArgumentError(
                f"--init {name}={value}: not a number (use 0.3 or 0.7/0.6/0.5)"
            ) from None
        if not all(math.isfinite(v) for v in numbers) or len(numbers) not in (1, 2, 3):
            raise FitArgumentError(f"--init {name}={value}: expected 1 or 3 finite numbers")
        out[name] = np.asarray(numbers, dtype=float)
    return out


def _to_q(f: Field, value: np.ndarray) -> np.ndarray:
    """A scene value (or init) to q, checked against its range."""
    if f.type.bijector is bj.DIRECTION:
        return bj.direction_to_angles(value, f.name)
    if value.size not in (1, f.size):
        raise FitError(f"{f.name}: expected 1 or {f.size} numbers, got {value.size}")
    q = np.broadcast_to(value, (f.size,)).astype(float)
    inside = f.type.bijector.inside
    if inside is not None and not np.all(inside(q)):
        raise FitError(f"{f.name}={_fmt(value)} is outside its range {f.type.bijector.range}")
    return q


def _fmt(q) -> str:
    return "/".join(f"{v:g}" for v in np.ravel(q))


def host_camera(scene: Scene):
    """The scene's camera as numpy values (host arithmetic: no eager JAX)."""
    c = scene.camera
    return types.SimpleNamespace(
        **{k: np.asarray(getattr(c, k), float) for k in ("position", "lookat", "worldup", "fov")}
    )


def q_to_p(f: Field, q, scene: Scene | None = None):
    """The scene's value of a field from its part of q; a lookat's is relative to the
    scene's camera (``bijectors.plane_point``). Traceable; with numpy q, on the host."""
    if f.type.bijector is bj.DIRECTION:
        return bj.angles_to_direction(q)
    if f.type.bijector is bj.PLANE:
        if isinstance(q, np.ndarray):
            return bj.plane_point(q, host_camera(scene))
        return bj.plane_point(q, scene.camera, jnp)
    return q[0] if f.size == 1 else q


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
        parts = zip(self.fields, self._split(u).values())
        return jnp.concatenate([f.type.bijector.to_q(part) for f, part in parts])

    @functools.partial(jax.jit, static_argnums=0)
    def q_of_scaled_u(self, us, scale):
        """``q_of_u(us / scale)`` as one compiled program, kept per spec and shapes (specs
        are hashable): from Python, the bijectors' operations one at a time cost more than a
        render, and a new jit per call would compile anew (``solve``'s steps, the polish)."""
        return self.q_of_u(us / scale)

    def dq_du(self, u):
        """dq/du at u, one value a component (traceable): the bijectors act elementwise, so
        the Jacobian is diagonal, and one jvp with a tangent of ones gives that diagonal."""
        return jax.jvp(self.q_of_u, (u,), (jnp.ones_like(u),))[1]

    def u_of_q(self, q) -> np.ndarray:
        q = np.asarray(q, float)
        parts = zip(self.fields, self._split(q).values())
        return np.concatenate([f.type.bijector.to_u(part) for f, part in parts])

    def p_of_q(self, q, scene: Scene) -> dict:
        """{field name: scene value} from q and the scene it applies to (traceable)."""
        parts = zip(self.fields, self._split(q).values())
        return {f.name: q_to_p(f, part, scene) for f, part in parts}

    def q_of_scene(self, scene: Scene, init: dict | None = None) -> np.ndarray:
        """q at the scene's values, or at ``init`` where given (checked against ranges)."""
        init = init or {}
        parts = []
        for f in self.fields:
            value = init.get(f.name)
            if f.type.bijector is bj.PLANE:  # the lookat seen from the (initial) camera
                value = f.value(scene) if value is None else value
                camera = host_camera(scene)
                try:
                    eye = np.broadcast_to(init.get("camera", camera.position), (3,))
                    parts.append(bj.plane_offsets(value, eye, camera, f.name))
                except FitError as err:
                    raise FitArgumentError(f"--init {err}") from None
                continue
            if value is None:
                parts.append(_to_q(f, f.value(scene)))
                continue
            try:
                parts.append(_to_q(f, value))
            except FitError as err:  # an --init value: a bad argument (exit 2)
                raise FitArgumentError(f"--init {err}") from None
        return np.concatenate(parts)

    def apply(self, scene: Scene, q) -> Scene:
        """The scene with the fitted fields set from q (traceable: grad flows to q); a
        lookat's offsets are relative to this scene's camera, before any field is set."""
        for f, value in zip(self.fields, self.p_of_q(q, scene).values()):
            scene = f.set(scene, value)
        return scene

    def moves_geometry(self) -> bool:
        return any(f.type.geometry for f in self.fields)

    def nested(self, values: dict, n_lights: int) -> dict:
        """{field name: numpy value} nested as the scene file: material, lights, ambient, camera."""
        out: dict = {}
        by_name = {f.name: f for f in self.fields}
        for name, value in values.items():
            if isinstance(value, bool):
                v = value
            else:
                v = np.asarray(value, float)
                v = float(v.reshape(-1)[0]) if v.size == 1 else [float(x) for x in v.reshape(-1)]
            (by_name.get(name) or field(name)).nest(out, v, n_lights)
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
            out.append(
                (
                    trades,
                    "light0",
                    f"per channel, {coefficients} * a with every light colour / a renders the same "
                    "image",
                )
            )
    if "ka" in names and "ambient" in names:
        out.append(
            ("ka and ambient", "ambient", "per channel only the product ka * ambient is seen")
        )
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
        raise FitArgumentError(f"nothing to fit: name at least one of {names_help()}")
    moving = [n for n in names if field(n).type.geometry]
    if moving and mode != "soft":
        raise FitArgumentError(
            f"fitting {', '.join(moving)} moves edges: use --mode soft (hard-mode gradients do not "
            "see edges)"
        )
    held, notes = [], []
    for trades, hold, why in gauge_ambiguities(names, scene):
        if gauge == "refuse":
            raise FitArgumentError(
                f"{trades} are not identifiable together ({why}): hold one fixed "
                f"(e.g. leave {hold} out of --fit) or pass --gauge fix (holds {hold} at the "
                "scene's value)"
            )
        if gauge == "fix":
            names = [n for n in names if n != hold]
            held.append(hold)
            notes.append(f"gauge: {hold} held at the scene's value ({trades}: {why})")
        else:
            notes.append(f"not identifiable: {trades} ({why})")
    return ParamSpec(fields=tuple(field(n) for n in names), held=tuple(held), notes=tuple(notes))
