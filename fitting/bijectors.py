"""How a constrained scene value q maps to an unconstrained solver variable u, one bijector a
kind of field (``fields.FIELDS`` names the kind of each).

    kind       q from u               range of q
    unit       sigmoid(u)             [0, 1]
    colour     softplus(u)            >= 0
    log        exp(u)                 > 0
    fov        180 sigmoid(u)         (0, 180) degrees
    free       u                      any
    direction  u                      two angles (theta from +z, phi about z, radians); the
                                      scene's value is their unit vector
    plane      u                      two offsets (scene units) in the plane through the
                                      scene's lookat across its line of sight, along the
                                      image's right and up (``plane_frame``): the scene's
                                      value is that point; a lookat moved along the line of
                                      sight renders the same image, so it has two degrees of
                                      freedom, not three

An init on the boundary of its range (kd = 0, a colour of 0) starts just inside it
(``EDGE``), where the transform's slope is small but not zero; outside it is an error.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

EDGE = 1e-3  # how far inside [0, 1] (or above 0) a boundary init starts
AT_EDGE = 1e-4  # a fitted value this close to a bound is at the edge of its range


def _logit(q):
    return np.log(q) - np.log1p(-q)


def _softplus_inverse(q):
    return q + np.log(-np.expm1(-q))


@dataclasses.dataclass(frozen=True)
class Bijector:
    """q = to_q(u) (traceable) and u = to_u(q) (numpy); ``inside`` says whether q is in the
    range (None: always), ``range`` how the error message names it; ``at_edge`` marks the
    components at the edge of the range; ``starts`` is where extra starts of a multi-start
    fit draw q from ((low, high, on a log scale), None: they keep the given start)."""

    name: str
    to_q: Callable
    to_u: Callable
    inside: Callable | None = None
    range: str = ""
    at_edge: Callable | None = None
    starts: tuple | None = None


UNIT = Bijector(
    "unit",
    jax.nn.sigmoid,
    lambda q: _logit(np.clip(q, EDGE, 1 - EDGE)),
    lambda q: (q >= 0) & (q <= 1),
    "[0, 1]",
    lambda q: (q < AT_EDGE) | (q > 1 - AT_EDGE),
    (0.05, 0.95, False),
)
COLOUR = Bijector(
    "colour",
    jax.nn.softplus,
    lambda q: _softplus_inverse(np.maximum(q, EDGE)),
    lambda q: q >= 0,
    "(colours are >= 0)",
    lambda q: q < AT_EDGE,
    (0.05, 1.5, False),
)
LOG = Bijector(
    "log",
    jnp.exp,
    np.log,
    lambda q: q > 0,
    "(spec > 0: it is fitted on a log scale)",
    starts=(1.0, 100.0, True),
)
FOV = Bijector(
    "fov",
    lambda u: 180 * jax.nn.sigmoid(u),
    lambda q: _logit(q / 180),
    lambda q: (q > 0) & (q < 180),
    "(0, 180) degrees",
)
FREE = Bijector("free", lambda u: u, lambda q: q)
DIRECTION = Bijector("direction", lambda u: u, lambda q: q)
PLANE = Bijector("plane", lambda u: u, lambda q: q)


def direction_to_angles(v: np.ndarray, label: str) -> np.ndarray:
    """A direction (3 numbers, not all 0) to its angles (theta, phi)."""
    from .errors import FitError

    v = np.broadcast_to(v, (3,)) if v.size == 1 else v
    if v.size != 3 or not np.linalg.norm(v) > 0:
        raise FitError(f"{label}: a direction needs 3 numbers, not all 0")
    v = v / np.linalg.norm(v)
    return np.asarray([math.acos(max(-1.0, min(1.0, v[2]))), math.atan2(v[1], v[0])])


def angles_to_direction(q):
    """The unit vector of angles (theta, phi) (traceable)."""
    theta, phi = q[0], q[1]
    return jnp.stack([jnp.sin(theta) * jnp.cos(phi), jnp.sin(theta) * jnp.sin(phi), jnp.cos(theta)])


def plane_frame(camera, xp=np):
    """(origin, right, up) of the lookat plane of a camera: its lookat, and the rows X and Y
    of ``diffgz.camera.Xiw`` (the image's right and up, across the line of sight Z):

        Z = unit(lookat - position),  Y = unit(up - (up.Z) Z),  X = Y x Z

    A worldup along the line of sight gives X = Y = 0 (offsets that move nothing), never NaN.
    xp: numpy for host values (float64), jax.numpy under a trace."""

    def unit(v):
        squared = xp.sum(v * v)
        positive = squared > 0
        return v * xp.where(positive, 1 / xp.sqrt(xp.where(positive, squared, 1)), 0)

    origin = camera.lookat
    sight = unit(origin - camera.position)
    up = unit(camera.worldup - xp.sum(camera.worldup * sight) * sight)
    return origin, xp.cross(up, sight), up


def plane_point(q, camera, xp=np):
    """The lookat point of plane offsets q (2) for a camera's frame (traceable with xp=jnp)."""
    origin, right, up = plane_frame(camera, xp)
    return origin + q[0] * right + q[1] * up


def plane_offsets(point, eye, camera, label: str) -> np.ndarray:
    """The plane offsets (2) of the lookat that aims a camera at ``eye`` towards ``point``:
    where the ray from eye through point crosses the camera's lookat plane (numpy)."""
    from .errors import FitError

    origin, right, up = plane_frame(camera)
    sight = np.cross(right, up)
    ray = np.asarray(point, float) - eye
    along = float(ray @ sight)
    if not along > 1e-12 * max(np.linalg.norm(ray), 1e-300):
        raise FitError(
            f"{label}: the lookat does not lie in front of the scene's camera "
            "(more than 90 degrees off its line of sight)"
        )
    hit = eye + ray * (float((origin - eye) @ sight) / along) - origin
    return np.asarray([hit @ right, hit @ up])
