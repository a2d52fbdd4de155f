"""Numerical stability: the renderer's gradient check on stiff and extreme cases
(``diffgz.gradcheck``), then fits from far starts, saturation and 8-bit noise.

    python -m fitting stability            # every case, float32 and float64, both modes
"""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from diffgz.gradcheck import TOLERANCE, header, passes, run_suite
from diffgz.progress import Progress
from diffgz.scene import Material


def main(argv=None) -> int:
    t0 = time.perf_counter()
    print(
        "diffgz stability: forward and gradient finite; gradient error against float64 central "
        "differences"
    )
    print(
        f"(tolerance {TOLERANCE['float64']:g} in float64, {TOLERANCE['float32']:g} in float32); "
        "16x16 scenes\n"
    )
    print(header())
    rows = run_suite(progress=True)
    failed = [r for r in rows if not passes(r)]
    print(f"\n{len(rows)} rows, {len(failed)} failed, {time.perf_counter() - t0:.1f} s")
    stiff = stiff_fits(progress=True)
    return 1 if failed or not all(s.ok for s in stiff) else 0


# ---------------------------------------------------------------------------------------
# Stiff fits (item 2): far starts, saturation, 8-bit noise.


@dataclasses.dataclass
class StiffFit:
    name: str
    fit: str
    init: str
    relative_error: float
    iterations: int
    wall_s: float
    converged: bool
    message: str
    finite: bool
    history: list

    @property
    def ok(self) -> bool:
        """Reached 1e-3, or stopped and said why; never a non-finite parameter."""
        return self.finite and (self.relative_error <= 1e-3 or not self.converged)


def stiff_cases():
    from diffgz.presets import default_scene

    base = default_scene(64, 64)
    m = base.material
    glossy = base.replace(material=Material(m.ka, m.kd, m.ks, jnp.asarray(1000.0, m.spec.dtype)))
    bright = eqx.tree_at(lambda s: s.lights.color, base, base.lights.color * 3)
    return [
        ("spec from 1, truth 1000", glossy, "spec", "spec=1", {}),
        ("Kd from 0.01", base, "kd", "kd=0.01", {}),
        ("light colours from 0", base, "lights", "lights=0", {}),
        ("saturation (lights x 3), Kd from 0.3", bright, "kd", "kd=0.3", {}),
        (
            "8-bit target (128 px), kd,ks,spec from far",
            default_scene(128, 128),
            "kd,ks,spec",
            "kd=0.05,ks=0.9,spec=2",
            {"quantize": True},
        ),
        # Here LM turns the broad highlight off (Ks -> 0) and spec -> infinity: a corner
        # where spec has no effect. It must say so, not return it as an answer.
        (
            "8-bit target (256 px), from ks=0.9, spec=2",
            default_scene(256, 256),
            "kd,ks,spec",
            "kd=0.05,ks=0.9,spec=2",
            {"quantize": True},
        ),
    ]


def stiff_fits(progress: bool = False) -> list[StiffFit]:
    from .problem import build_problem, synthetic_target
    from .solvers import relative_error, solve

    out = []
    cases = stiff_cases()
    done = Progress(len(cases), "fits")
    if progress:
        print(
            "\nstiff fits (torus, 64x64 unless named, hard mode, LM, float32)\n"
            f"{'case':<40} {'rel err':>9} {'iters':>5} {'wall s':>7}  result"
        )
    for name, scene, fit, init, opts in cases:
        target = synthetic_target(scene, **opts)
        problem = build_problem(scene, target, fit, init)
        truth = problem.spec.q_of_scene(scene)
        r = solve(problem, "lm", truth=truth, max_steps=200)
        finite = bool(np.all(np.isfinite(r.q)))
        s = StiffFit(
            name,
            fit,
            init,
            relative_error(r.q, truth),
            r.iterations,
            r.wall_s,
            r.converged,
            r.message,
            finite,
            r.history,
        )
        out.append(s)
        if progress:
            print(
                f"{name:<40} {s.relative_error:>9.2e} {s.iterations:>5} {s.wall_s:>7.3f}  "
                f"{s.message}  {done.step()}"
            )
    return out


if __name__ == "__main__":
    import sys

    sys.exit(main())
