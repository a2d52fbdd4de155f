"""A fitting problem: targets of known geometry, what is fitted, and the residual.

    r(q) = mask * (render(scene(q)) - target)        over every view, flattened

With fixed geometry each view is rasterised once and the residual re-shades that raster
(``diffgz.shade``): in hard mode the material and lights do not move edges, so the
gradients are exact. Fitting the camera (soft mode only) renders through the soft
rasteriser under jit at every evaluation.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import diffgz
from diffgz import programs
from diffgz.cache import enable_compilation_cache
from diffgz.defaults import DEFAULT_GAMMA, DEFAULT_K, DEFAULT_SIGMA
from diffgz.scene import Scene, as_array

from .errors import FitArgumentError, FitError
from .params import ParamSpec, make_spec, parse_init
from .targets import Target, as_target, check_size

_SOURCE = Path(__file__).resolve().parent  # this package's source, in compiled programs' keys
MODES = ("hard", "soft")
MASKS = ("auto", "all", "foreground")


class Data(eqx.Module):
    """The traced inputs of the residual: per view, its scene, raster, target and mask."""

    scenes: tuple
    fragments: tuple  # diffgz.Fragments, or None where the raster moves
    targets: tuple  # (H, W, 3)
    masks: tuple  # (H, W, 1) 0/1
    sigma: jax.Array  # soft mode's coverage blur and depth temperature, where the raster moves:
    gamma: jax.Array  # traced, so that a schedule over them (``schedule``) compiles nothing new


@dataclasses.dataclass
class Problem:
    """Everything a solver needs; ``residual(q, data)`` is pure (jit, grad, jacfwd)."""

    spec: ParamSpec
    data: Data
    q0: np.ndarray  # the initial q
    mode: str
    sigma: float  # the soft mode's values as given; ``data`` holds them as traced arrays of
    gamma: float  # the scene's dtype (float32 rounds 0.01), which the programs read
    K: int
    sources: tuple  # where each target came from
    encodings: tuple
    noises: tuple = ()  # each target's quantisation noise (``Target.noise``; None: unknown)
    mask: str = "all"  # the pixels that count: "all" or "foreground" (``build_problem``)
    # ``compiled``'s programs, by everything that shapes them, so that later solves of this
    # problem (and of its copies with another q0: --starts) reuse them
    _programs: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)

    @property
    def noise_floor(self) -> float | None:
        """The rmse that quantisation alone leaves (the largest over the views), or None
        where a target's noise is unknown (float arrays)."""
        if not self.noises or any(n is None for n in self.noises):
            return None
        return max(self.noises)

    @property
    def n_residuals(self) -> int:
        """Residuals that count (mask pixels x 3)."""
        return int(sum(float(np.sum(np.asarray(m))) for m in self.data.masks) * 3)

    def compiled(self, name: str, fn, *args, key=()):
        """``diffgz.programs.compiled``: fn (which calls ``residual``) compiled for args like
        ``args``, outputs flat, once per problem (``_programs``) and kept on disk under a key
        that adds to ``key`` what shapes the residual besides its arguments: the mode, K, the
        fitted fields and this package's source (sigma and gamma are traced, in ``data``)."""
        problem = (self.mode, repr(self.K), ",".join(self.spec.names), repr(self.spec.held))
        leaves, treedef = jax.tree_util.tree_flatten(args)
        mine = (name, *key, *problem, str(treedef), *(str(jax.typeof(a)) for a in leaves))
        if mine not in self._programs:
            self._programs[mine] = programs.compiled(
                name, fn, *args, key=(*key, *problem), packages=(_SOURCE,)
            )
        return self._programs[mine]

    def _image(self, scene, fragments, q, data: Data, mode=None):
        """A view's float image at q: its fixed raster re-shaded, or a render where the
        raster moves (soft, or ``mode``)."""
        fitted = self.spec.apply(scene, q)
        if fragments is None:
            # Listed whatever the size (``diffgz.shade``): a fit whose raster moves renders
            # thousands of times, and most of its K slots are empty.
            if mode == "hard":
                return diffgz.render(fitted, listing="always")
            return diffgz.render(
                fitted, "soft", sigma=data.sigma, gamma=data.gamma, K=self.K, listing="always"
            )
        return diffgz.shade(fragments, fitted)

    def residual(self, q, data: Data):
        parts = []
        for scene, fragments, target, mask in zip(
            data.scenes, data.fragments, data.targets, data.masks
        ):
            parts.append(((self._image(scene, fragments, q, data) - target) * mask).reshape(-1))
        return parts[0] if len(parts) == 1 else jnp.concatenate(parts)

    def render(self, q, view: int = 0, mode: str | None = None):
        """The float image of a view at q (for display), compiled once per problem shape;
        ``mode="hard"`` renders it hard where the raster moves (``model_bias``)."""
        q = as_array(q, self.data.scenes[view].dtype)

        def image(q, d):
            return self._image(d.scenes[view], d.fragments[view], q, d, mode)

        name = f"fit-render-{view}" + ("-hard" if mode == "hard" else "")
        (out,) = self.compiled(name, image, q, self.data)(q, self.data)
        return out

    def with_blur(self, sigma: float, gamma: float, q0=None) -> "Problem":
        """This problem at another sigma and gamma (and start q0), sharing its compiled
        programs: only a fit whose raster moves renders at sigma in every step."""
        if self.mode != "soft" or not self.spec.moves_geometry():
            raise FitArgumentError(
                "a sigma schedule needs a soft-mode fit that moves the camera "
                "(with fixed geometry, fit in hard mode: it is exact)"
            )
        dtype = self.data.targets[0].dtype
        data = dataclasses.replace(
            self.data, sigma=as_array(sigma, dtype), gamma=as_array(gamma, dtype)
        )
        q0 = self.q0 if q0 is None else np.asarray(q0, float)
        return dataclasses.replace(self, data=data, sigma=float(sigma), gamma=float(gamma), q0=q0)


def build_problem(
    scene: Scene | list,
    targets,
    fit,
    init=None,
    *,
    mode: str = "hard",
    mask: str = "auto",
    gauge: str = "refuse",
    encoding: str = "auto",
    sigma: float = DEFAULT_SIGMA,
    gamma: float = DEFAULT_GAMMA,
    K: int = DEFAULT_K,
    cache: bool = True,
) -> Problem:
    """A Problem from a scene (or one scene per target), targets (paths, arrays or
    ``Target``s; several views or lightings share the fitted parameters), the names to fit
    (a list or "kd,ks,spec") and an init ("kd=0.3,spec=5" or a dict; default the scene's
    values). See ``params.make_spec`` for ``gauge``. ``cache``: turn on the persistent
    compilation cache (``diffgz.cache``; ``DIFFGZ_CACHE=0`` also turns it off)."""
    if cache:
        enable_compilation_cache()
    if mode not in MODES:
        raise FitArgumentError(f"unknown mode {mode!r}: expected hard or soft")
    if mask not in MASKS:
        raise FitArgumentError(f"unknown mask {mask!r}: expected one of {', '.join(MASKS)}")
    if isinstance(targets, (str, bytes)) or not isinstance(targets, (list, tuple)):
        targets = [targets]
    if not targets:
        raise FitError("no target image given")
    targets = [as_target(t, encoding) for t in targets]
    scenes = list(scene) if isinstance(scene, (list, tuple)) else [scene] * len(targets)
    if len(scenes) != len(targets):
        raise FitError(
            f"{len(scenes)} scenes for {len(targets)} targets: give one scene, or one per target"
        )
    lights = {s.lights.color.shape[0] for s in scenes}
    if len(lights) != 1:
        raise FitError("the scenes of a multi-view fit must have the same number of lights")
    names = fit.split(",") if isinstance(fit, str) else list(fit)
    spec = make_spec(names, scenes[0], gauge, mode)
    mask = resolve_mask(mask, spec)
    init = parse_init(init)
    unknown = [n for n in init if n not in _init_names(spec)]
    if unknown:
        raise FitArgumentError(
            f"--init {unknown[0]}: not a fitted parameter (fitted: {', '.join(spec.names)})"
        )
    q0 = spec.q_of_scene(scenes[0], _expand_init(init, spec))

    frags, images, masks = [], [], []
    for s, t in zip(scenes, targets):
        check_size(t, s.width, s.height)
        dtype = s.dtype
        # A fixed raster is compacted once, so that each step shades what is on screen; its
        # programs are kept (a second run of the fit reads them back).
        hard = programs.compact(s)
        if mode == "hard":
            f = hard
        elif spec.moves_geometry():
            f = None
        else:
            f = programs.compact(s, "soft", sigma=sigma, gamma=gamma, K=K)
        if mask == "foreground":
            covered = _drawn(hard, s.width, s.height)
        else:
            covered = np.ones((s.height, s.width), bool)
        if not covered.any():
            raise FitError(f"{t.source}: the foreground mask is empty (no triangle on screen)")
        frags.append(f)
        images.append(as_array(t.image, dtype))
        masks.append(as_array(covered[..., None], dtype))
    dtype = scenes[0].dtype
    data = Data(
        tuple(scenes),
        tuple(frags),
        tuple(images),
        tuple(masks),
        as_array(sigma, dtype),
        as_array(gamma, dtype),
    )
    return Problem(
        spec,
        data,
        q0,
        mode,
        sigma,
        gamma,
        K,
        tuple(t.source for t in targets),
        tuple(t.encoding for t in targets),
        tuple(t.noise for t in targets),
        mask,
    )


def _drawn(rows, width: int, height: int) -> np.ndarray:
    """(H, W) where a hard raster's rows (``compact``) draw a triangle."""
    pixel, background = np.asarray(rows.pixel), np.asarray(rows.background).reshape(-1)
    drawn = np.zeros(width * height, bool)
    drawn[pixel[(pixel < width * height) & (background < 1)]] = True
    return drawn.reshape(height, width)


def resolve_mask(mask: str, spec: ParamSpec) -> str:
    """ "auto": "foreground" where the geometry is fixed, else "all".

    The background is a known constant that no fitted value changes, so its pixels carry no
    information on a fit of material or lights, only the quantisation of the target: the
    course's background (2048) sits on an 8-bit bin edge, and read at the bin centre every
    background pixel has the same residual of -8/4095, a bias that inflates the rmse and
    the standard errors (by about a third on pot4.cam.p). A fit that moves the silhouette
    (the camera) needs the background pixels, and keeps them."""
    if mask != "auto":
        return mask
    return "all" if spec.moves_geometry() else "foreground"


def _init_names(spec: ParamSpec) -> set:
    """The --init names that apply: the fields' own, and the groups of per-light fields."""
    return set(spec.names) | {f.type.group for f in spec.fields if f.type.group}


def _expand_init(init: dict, spec: ParamSpec) -> dict:
    out = {}
    for f in spec.fields:
        if f.name in init:
            out[f.name] = init[f.name]
        elif f.type.group in init:
            out[f.name] = init[f.type.group]
    return out


def synthetic_target(
    scene: Scene,
    quantize: bool = False,
    noise: float = 0.0,
    seed: int = 0,
    mode: str = "hard",
    **soft,
) -> Target:
    """The scene's own render (hard, or soft with ``soft`` = sigma, gamma, K) as a target:
    float, or quantised as an HW4 8-bit display (bin centres), plus Gaussian noise of
    standard deviation ``noise`` (added before quantising)."""
    from diffgz.images import to_8bit

    from .targets import decode

    def render(s):
        return diffgz.render(s, mode, **soft)

    # The render's program is kept (``diffgz.programs``): a second run reads it back.
    image = programs.run("target", render, scene, key=(mode, repr(sorted(soft.items()))))
    image = np.asarray(image, np.float64)
    if noise:
        image = image + np.random.default_rng(seed).normal(0, noise, image.shape)
    if quantize:
        display = np.asarray(diffgz.display(as_array(image, scene.dtype)))
        return decode(to_8bit(display), "hw4", "<synthetic 8-bit>")
    return Target(
        image, "<synthetic>" if not noise else f"<synthetic, noise {noise:g}>", "float", None
    )
