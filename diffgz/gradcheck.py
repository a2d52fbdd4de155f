"""The renderer's gradient check on stiff and extreme cases: a suite that prints its own table
(``python -m fitting stability`` runs it, then the stiff fits).

Every case is a 16 x 16 scene of the same static structure (4 triangles, Phong, 2 lights,
a Ks term, one model matrix), so that one compiled program per mode and precision serves
them all; a case changes numbers only. For each it reports whether the image and the
gradients are finite, and the gradient's error against float64 central differences:

    loss(theta) = sum(weights * image),  weights fixed in [0.5, 1.5]
    shading theta: Ka, Kd, Ks, spec, the light colours and directions, the ambient colour
    geometry: vertex positions and normals (finite always; compared where a case says so)
    error = |g - g_fd|_2 / |g_fd|_2 over the compared components (0 when both are 0)

A component is compared only where the function is smooth at the point: each case names
what it leaves out and why (its ``note``: what the code does at that discontinuity), and
``tests/test_stability.py`` asserts those behaviours. Thresholds: 1e-4 in float64, 1e-2 in
float32.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import pipeline
from .progress import Progress
from .scene import Lights, Material, Mesh, Scene, make_scene

SIZE = 16
T = 4
TOLERANCE = {"float64": 1e-4, "float32": 1e-2}
SHADING = ("ka", "kd", "ks", "spec", "light_color", "light_dir", "ambient")
OFF = [
    [100.0, 100.0, 0.0],
    [101.0, 100.0, 0.0],
    [100.0, 101.0, 0.0],
]  # a padding triangle, off screen
H = np.array([0.3, 0.2, -0.93]) + np.array([0.0, 0.0, -1.0])
H = H / np.linalg.norm(H)  # the half vector of light 0 and the eye: R.E = 1 there


@dataclasses.dataclass
class Case:
    """One row: numbers for the fixed-structure scene, what to compare, what happens."""

    name: str
    positions: list = None  # (T, 3, 3) model space
    normals: list = None
    light_dir: list = ((0.3, 0.2, -0.93), (-0.5, 0.3, -0.8))
    light_color: list = ((0.6, 0.5, 0.4), (0.3, 0.4, 0.5))
    material: dict = None
    camera: tuple = ((0.0, 0.0, -1000.0), float(2 * np.degrees(np.arctan(2.5 / 1000))))
    scale: float = 1.0  # model matrix: uniform scale (positions are divided by it)
    sigma: float = 0.5
    gamma: float = 0.01
    modes: tuple = ("hard", "soft")
    exclude: tuple = ()  # shading fields left out of the comparison
    geometry: bool = False  # compare vertex-position gradients too (soft mode)
    fd_step: float = 1e-6  # relative central-difference step
    note: str = "smooth"


def _base_positions():
    return [
        # Vertex depths all differ: the soft depth range is a min/max over vertices (a kink at ties).
        [[-1.6, -1.3, 0.0], [1.4, -1.0, 0.02], [0.1, 1.5, 0.05]],
        [[-0.6, -0.4, -0.3], [0.9, -0.2, -0.32], [0.0, 0.9, -0.34]],
        OFF,
        OFF,
    ]


def _base_normals():
    tilt = [[0.2, 0.1, -1.0], list(H), [-0.3, 0.2, -1.0]]
    return [tilt, [[0.1, -0.2, -1.0], [0.0, 0.0, -1.0], [0.3, 0.3, -1.0]], tilt, tilt]


def _fill(triangles, normals=None):
    p = [list(t) for t in triangles] + [OFF] * (T - len(triangles))
    n = normals if normals is not None else _base_normals()[: len(triangles)]
    n = [list(x) for x in n] + [_base_normals()[0]] * (T - len(n))
    return p, n


def _flat_normals(n, count=T):
    return [[list(n)] * 3 for _ in range(count)]


FULL = [[-40.0, -40.0, 0.0], [40.0, -40.0, 0.0], [0.0, 40.0, 0.0]]  # covers the screen


def cases() -> list[Case]:
    """Every case of the stability issue (item 1)."""
    out = []
    for s in (0.0, 1.0, 32.0, 1e3, 1e4):
        c = Case(f"spec s = {s:g}", material={"spec": s})
        if s == 0:
            c.exclude, c.note = (
                ("spec",),
                "0^0 = 1 (powf): where R.E = 0 the term jumps from 1 at s = 0 to 0 for s > 0; "
                "d/ds there is 0",
            )
        out.append(c)
    one = _flat_normals([0.0, 0.0, -1.0])
    out.append(Case("R.E = 1 exactly", positions=_fill([FULL])[0], normals=one, light_dir=((0.0, 0.0, -1.0), (0.0, 0.0, -1.0)),
                    exclude=("light_dir",),
                    note="R.E = 1 is the clamp's upper end: a kink in L; the gradient there is the clamp's (JAX: 1/2 of each side)"))  # fmt: skip
    out.append(Case("R.E = 0 (R perpendicular to E)", positions=_fill([FULL])[0], normals=_flat_normals([0.6, 0.0, -0.8]),
                    light_dir=((-0.28, 0.0, -0.96), (-0.28, 0.0, -0.96)), exclude=("light_dir",),
                    note="R.E = 0 is the clamp's lower end: (R.E)^s and its gradients are 0 there (safe_pow)"))  # fmt: skip
    for v, label in ((1e-7, "+1e-7"), (-1e-7, "-1e-7"), (0.0, "0 exactly")):
        # N = (0, 0, -1) (N.E = 1); L = (1, 0, -v): N.L = v.
        c = Case(f"N.L = {label}", positions=_fill([FULL])[0], normals=one, light_dir=((1.0, 0.0, -v), (1.0, 0.0, -v)),
                 fd_step=1e-9, note="smooth on its side of the sign rule (step 1e-9 < |N.L|)")  # fmt: skip
        if v == 0:
            c.exclude, c.note = (
                ("light_dir",),
                "sign rule boundary: the light adds nothing at N.L = 0 and its gradient in N and "
                "L is 0",
            )
        out.append(c)
    for v, label in ((1e-7, "+1e-7"), (-1e-7, "-1e-7"), (0.0, "0 exactly")):
        # N = (1, 0, -v): N.E = v; L = (0.6, 0, -0.8): N.L = 0.6 + 0.8 v (> 0).
        c = Case(f"N.E = {label}", positions=_fill([FULL])[0], normals=_flat_normals([1.0, 0.0, -v]),
                 light_dir=((0.6, 0.0, -0.8), (0.6, 0.0, -0.8)), fd_step=1e-9,
                 note="smooth on its side of the sign rule: N.E and N.L of one sign lit, else not")  # fmt: skip
        if v == 0:
            c.note = "sign rule boundary: at N.E = 0 no light adds anything (gradient 0 in N); shading fields stay smooth"
        out.append(c)
    p, n = _fill(_base_positions()[:2])
    zero = [list(x) for x in n]
    zero[0] = [[0.0, 0.0, 0.0]] * 3
    out.append(Case("zero-length normals", positions=p, normals=zero,
                    note="a zero normal faces nothing: every light drops out (sign rule at 0), ambient only; gradient 0"))  # fmt: skip
    tiny = [list(x) for x in n]
    tiny[0] = [[1e-15 * a for a in v] for v in n[0]]
    out.append(Case("near-zero normals (1e-15)", positions=p, normals=tiny, geometry=False,
                    note="normalised like any other (safe_normalize works to |N|^2 >= the smallest normal float)"))  # fmt: skip
    flipped = [[[-a for a in v] for v in t] for t in n]
    out.append(Case("normals opposite to the face", positions=p, normals=flipped,
                    note="back-lit by the sign rule (N.L and N.E both negative: N flipped); smooth"))  # fmt: skip
    deg = {
        "zero area (collinear)": [[-1.0, -1.0, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 0.0]],
        "coincident vertices": [[0.3, 0.2, 0.0]] * 3,
        "two coincident vertices": [[-1.0, -1.0, 0.0], [-1.0, -1.0, 0.0], [1.0, 1.2, 0.0]],
    }
    for name, tri in deg.items():
        out.append(Case(f"degenerate: {name}", positions=_fill([_base_positions()[0], tri])[0],
                        note="zero-area triangles draw nothing in either mode (a jump as the area leaves 0); gradient 0"))  # fmt: skip
    sliver = [[-1.8, 0.13, 0.0], [1.8, 0.13, 0.0], [0.0, 0.13 + 3.6e-6, 0.0]]
    out.append(Case("sliver (aspect 1e6)", positions=_fill([_base_positions()[0], sliver])[0],
                    note="hard: covers no pixel centre; soft: a line of coverage about 1/2; the nearest edge switches (kinks): geometry not compared"))  # fmt: skip
    sub = [[0.05, 0.05, -0.5], [0.12, 0.06, -0.5], [0.07, 0.14, -0.5]]
    out.append(Case("sub-pixel triangle", positions=_fill([_base_positions()[0], sub])[0], geometry=True,
                    note="hard: drawn only where it holds a pixel centre; soft: smooth"))  # fmt: skip
    left = [[0.0, -1.5, 0.0], [0.0, 1.5, 0.0], [-1.5, 0.0, 0.0]]
    right = [[0.0, -1.5, 0.0], [1.5, 0.0, 0.0], [0.0, 1.5, 0.0]]
    out.append(Case("edge through pixel centres (shared)", positions=_fill([left, right])[0],
                    note="hard: the top-left rule gives each centre on the edge to one triangle; soft: D = 1/2 + 1/2"))  # fmt: skip
    vtx = [[0.0, 0.0, 0.0], [1.5, 0.3, 0.0], [0.4, 1.5, 0.0]]
    out.append(Case("vertex on a pixel centre", positions=_fill([vtx])[0],
                    note="hard: the centre is covered by the top-left rule or not at all; soft: smooth"))  # fmt: skip
    a = _base_positions()[0]
    fight_n = _base_normals()[:1] + [_flat_normals([0.3, 0.0, -1.0], 1)[0]] + _base_normals()[:1]
    out.append(Case("coincident triangles (z-fighting)", positions=_fill([a, a])[0], normals=_fill([a, a], fight_n[:2])[1],
                    note="hard: the earlier triangle wins equal z; soft: each takes half (P = 1/2)"))  # fmt: skip
    out.append(Case("three coincident triangles", positions=_fill([a, a, a])[0], normals=_fill([a, a, a], fight_n)[1],
                    note="soft: every T_k is 0; the transmittance floor splits the pixel by coverage (weights defined)"))  # fmt: skip
    behind = [[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, -2000.0]]
    out.append(Case("vertex behind the eye", positions=_fill([_base_positions()[0], behind])[0],
                    note="a triangle with a vertex behind the eye is skipped (no clipping, as the course)"))  # fmt: skip
    straddle = [
        [-1.0, -1.0, -1500.0],
        [1.0, -1.0, -500.0],
        [0.0, 1.0, -500.0],
    ]  # crosses the eye's plane
    out.append(Case("triangle straddling the eye", positions=_fill([_base_positions()[0], straddle])[0],
                    note="a vertex behind the eye: skipped (no clipping); one in the eye's plane is in front"))  # fmt: skip
    p, n = _fill(_base_positions()[:2])
    out.append(
        Case(
            "huge model coordinates (1e6)",
            positions=(np.asarray(p) * 1e6).tolist(),
            normals=n,
            scale=1e-6,
        )
    )
    out.append(
        Case(
            "tiny model coordinates (1e-6)",
            positions=(np.asarray(p) * 1e-6).tolist(),
            normals=n,
            scale=1e6,
        )
    )
    out.append(Case("FOV 1 degree", positions=p, normals=n, camera=((0.0, 0.0, -10.0), 1.0)))
    out.append(Case("FOV 179 degrees", positions=p, normals=n, camera=((0.0, 0.0, -10.0), 179.0)))
    for s in (1e-4, 1e-2, 1.0, 10.0):
        out.append(Case(f"sigma = {s:g} px", positions=p, normals=n, sigma=s, modes=("soft",), geometry=s >= 1e-2,
                        note="coverage exactly 0/1 beyond sigma: at 1e-4 px hardly any pixel is near an edge, and geometry gradients vanish"))  # fmt: skip
    for g in (1e-6, 1e-4, 1e-2, 1.0):
        out.append(Case(f"gamma = {g:g}", positions=p, normals=n, gamma=g, modes=("soft",), geometry=g >= 1e-2,
                        note="the depth sigmoid saturates to 0/1 for small gamma (float32 at |dz'| > 17 gamma)"))  # fmt: skip
    out.append(
        Case(
            "no triangle on screen",
            positions=[OFF] * T,
            normals=n,
            note="background only; every gradient is 0",
        )
    )
    out.append(
        Case("triangle covering the screen", positions=_fill([FULL])[0], normals=n[:1] + n[1:])
    )
    out.append(Case("saturation: light colours 10", positions=p, normals=n, light_color=((10.0,) * 3, (10.0,) * 3),
                    note="the clamp to [0, 1]: no gradient flows through clamped pixels (0 there), the rest is smooth"))  # fmt: skip
    out.append(Case("generic (geometry compared)", positions=p, normals=n, geometry=True))
    return out


# Not scene.DEFAULT_MATERIAL: a broader highlight (spec 8, Ks 0.3), so that the specular term
# (and its gradient) reaches many of the 16 x 16 pixels of every case.
CASE_MATERIAL = {"ka": 0.1, "kd": 0.6, "ks": 0.3, "spec": 8.0}


def build_scene(case: Case, dtype) -> Scene:
    positions, normals = case.positions, case.normals
    if positions is None:
        positions, normals0 = _fill(_base_positions()[:2])
        normals = normals if normals is not None else normals0
    if normals is None:
        normals = _fill(positions[:2])[1]
    m = {**CASE_MATERIAL, **(case.material or {})}
    f = lambda v: jnp.asarray(np.asarray(v, np.float64), dtype)  # noqa: E731
    (position, fov) = case.camera
    scale = np.diag([case.scale, case.scale, case.scale, 1.0])
    # A Material as it is: Ks = 0 is a case too, and kept an array to compare its gradient.
    material = Material(f([m["ka"]] * 3), f([m["kd"]] * 3), f([m["ks"]] * 3), f(m["spec"]))
    return make_scene(
        Mesh(f(positions), f(normals)),
        camera=dict(position=position, lookat=(0, 0, 0), worldup=(0, 1, 0), fov=fov),
        lights=Lights(f(case.light_dir), f(case.light_color)),
        ambient=(0.2, 0.2, 0.2),
        material=material,
        matrices=scale[None],
        width=SIZE,
        height=SIZE,
        interp="normals",
        dtype=dtype,
    )


def shading_params(scene: Scene) -> dict:
    m = scene.material
    return {"ka": m.ka, "kd": m.kd, "ks": m.ks, "spec": m.spec, "light_color": scene.lights.color,
            "light_dir": scene.lights.direction, "ambient": scene.ambient}  # fmt: skip


def with_params(scene: Scene, p: dict) -> Scene:
    return scene.replace(
        material=Material(p["ka"], p["kd"], p["ks"], p["spec"]),
        lights=Lights(p["light_dir"], p["light_color"]),
        ambient=p["ambient"],
    )


def image_fn(mode: str):
    def image(scene, sigma, gamma):
        if mode == "hard":
            return pipeline.render(scene)
        return pipeline.render(scene, "soft", sigma=sigma, gamma=gamma)

    return image


def _weights(dtype):
    return jnp.asarray(np.random.default_rng(0).uniform(0.5, 1.5, (SIZE, SIZE, 3)), dtype)


@dataclasses.dataclass
class Row:
    case: str
    mode: str
    dtype: str
    forward_finite: bool
    gradient_finite: bool
    error: float | None  # None: nothing compared
    compared: str
    note: str
    image: np.ndarray = None
    grads: dict = None


class Suite:
    """Compiled programs per (mode, dtype), shared by every case."""

    def __init__(self):
        self._cache = {}
        self._fd = {}  # (case, mode): float64 central differences, shared by both precisions

    def programs(self, mode, dtype):
        key = (mode, np.dtype(dtype).name)
        if key not in self._cache:
            image = image_fn(mode)
            w = _weights(dtype)

            def loss(p, geometry, scene, sigma, gamma):
                s = with_params(scene, p)
                s = eqx.tree_at(lambda q: (q.mesh.positions, q.mesh.normals), s, geometry)
                img = image(s, sigma, gamma)
                return jnp.sum(w * img), img

            # The image comes out of the gradient's program: one compilation for both.
            grad = jax.jit(jax.grad(loss, argnums=(0, 1), has_aux=True))
            batched = jax.jit(jax.vmap(lambda *a: loss(*a)[0], in_axes=(0, 0, None, None, None)))
            self._cache[key] = (grad, batched)
        return self._cache[key]

    def run(self, case: Case, mode: str, dtype) -> Row:
        dname = np.dtype(dtype).name
        grad, _ = self.programs(mode, dtype)
        scene = build_scene(case, dtype)
        sigma, gamma = jnp.asarray(case.sigma, dtype), jnp.asarray(case.gamma, dtype)
        p = shading_params(scene)
        geometry = (scene.mesh.positions, scene.mesh.normals)
        (gp, gg), img = grad(p, geometry, scene, sigma, gamma)
        img = np.asarray(img)
        assert img.dtype == np.dtype(dtype), (img.dtype, dtype)
        grads = {
            **{k: np.asarray(v) for k, v in gp.items()},
            "positions": np.asarray(gg[0]),
            "normals": np.asarray(gg[1]),
        }
        finite_f = bool(np.all(np.isfinite(img)))
        finite_g = all(bool(np.all(np.isfinite(v))) for v in grads.values())
        error, compared = self.compare(case, mode, grads)
        return Row(
            case.name, mode, dname, finite_f, finite_g, error, compared, case.note, img, grads
        )

    def fd_gradient(self, case: Case, mode: str) -> dict:
        """float64 central differences of the loss for every compared component."""
        _, batched = self.programs(mode, jnp.float64)
        scene = build_scene(case, jnp.float64)
        sigma, gamma = jnp.asarray(case.sigma, jnp.float64), jnp.asarray(case.gamma, jnp.float64)
        p = {k: np.asarray(v, np.float64) for k, v in shading_params(scene).items()}
        geometry = (np.asarray(scene.mesh.positions), np.asarray(scene.mesh.normals))
        names = [k for k in SHADING if k not in case.exclude]
        targets = [(k, None) for k in names] + (
            [("positions", 0)] if case.geometry and mode == "soft" else []
        )
        # Every +h and -h evaluation of every component in one batch, padded to one size for
        # all cases (the unperturbed point): one compiled program per mode.
        batch = 2 * (sum(v.size for v in p.values()) + geometry[0].size)
        ps = {k: np.broadcast_to(v, (batch, *v.shape)).copy() for k, v in p.items()}
        gs = [np.broadcast_to(g, (batch, *g.shape)).copy() for g in geometry]
        row, where = 0, []
        for key, gi in targets:
            base = p[key] if gi is None else geometry[gi]
            steps = case.fd_step * np.maximum(np.abs(base.reshape(-1)), 1.0)  # s = 0 is excluded
            rows = (ps[key] if gi is None else gs[gi]).reshape(batch, -1)
            for i, step in enumerate(steps):
                rows[row + 2 * i, i] += step
                rows[row + 2 * i + 1, i] -= step
            where.append((key, base.shape, row, steps))
            row += 2 * base.size
        batch_p = {k: jnp.asarray(v) for k, v in ps.items()}
        values = np.asarray(batched(batch_p, tuple(map(jnp.asarray, gs)), scene, sigma, gamma))
        out = {}
        for key, shape, row, steps in where:
            pairs = values[row : row + 2 * steps.size]
            out[key] = ((pairs[0::2] - pairs[1::2]) / (2 * steps)).reshape(shape)
        return out

    def compare(self, case, mode, grads):
        key = (case.name, mode)
        if key not in self._fd:
            self._fd[key] = self.fd_gradient(case, mode)
        fd = self._fd[key]
        if not fd:
            return None, "-"
        g = np.concatenate([grads[k].reshape(-1).astype(np.float64) for k in fd])
        f = np.concatenate([fd[k].reshape(-1) for k in fd])
        denominator = np.linalg.norm(f)
        err = (
            float(np.linalg.norm(g - f) / denominator)
            if denominator > 0
            else float(np.linalg.norm(g))
        )
        return err, ",".join(fd)


def run_suite(names: Callable | None = None, progress: bool = True) -> list[Row]:
    """Every case in both precisions and both modes (x64 is enabled for the duration)."""
    rows = []
    runs = [(case, mode, dtype) for case in cases() if names is None or names(case.name)
            for mode in case.modes for dtype in (jnp.float32, jnp.float64)]  # fmt: skip
    done = Progress(len(runs), "rows")
    with jax.enable_x64(True):
        suite = Suite()
        for case, mode, dtype in runs:
            rows.append(suite.run(case, mode, dtype))
            if progress:
                print(f"{format_row(rows[-1])}  {done.step()}", flush=True)
    return rows


def passes(row: Row) -> bool:
    ok = row.forward_finite and row.gradient_finite
    return ok and (row.error is None or row.error <= TOLERANCE[row.dtype])


def format_row(row: Row) -> str:
    err = "-" if row.error is None else f"{row.error:.1e}"
    return (f"{row.case:<38} {row.mode:<4} {row.dtype:<7} {'yes' if row.forward_finite else 'NO':>4} "
            f"{'yes' if row.gradient_finite else 'NO':>5} {err:>8} {'ok' if passes(row) else 'FAIL':>4}  {row.note}")  # fmt: skip


def header() -> str:
    h = f"{'case':<38} {'mode':<4} {'dtype':<7} {'fwd':>4} {'grad':>5} {'grad err':>8} {'':>4}  at the discontinuity / note"
    return h + "\n" + "-" * len(h)
