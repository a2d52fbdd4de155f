"""Soft-mode gradients on the course's teapot against central differences (issue 11, item 3):
the check the issue asks for, as a table, and the pixels that dominate each error.

    python -m bench.gradcheck_pot4                    # K = 4, the camera, 256 x 256, float64
    python -m bench.gradcheck_pot4 --K 1 2 4 8 --params all

loss = sum(w * render(scene, "soft", K=K)), w fixed normal weights, float64, sigma and gamma
the defaults unless given. For each parameter the autodiff derivative (one forward-mode
program) is compared with central differences at steps h (relative: h max(|x|, 1)), with
the issue's tolerances (1e-2, 1e-3, 1e-4 at h = 1e-4, 1e-5, 1e-6). The per-pixel error of
the difference quotient tells a jump (an error that grows as h shrinks) from a steep but
continuous feature (one that vanishes once h is below its width): the three pixels with
the largest error are listed (row, column) with their error, a "+" after a pixel that holds
more than K candidates (where the kept ones fade against the runner-up). The line after
splits the error between those pixels and the rest: the sum of |per-pixel error| over each
(the errors may cancel in the total, so the parts can exceed it).

    python -m bench.gradcheck_pot4 --K 16 --gamma 0.1    # the error at a softer depth order
"""

from __future__ import annotations

import argparse
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import diffgz
from bench._common import machine
from diffgz.data import TEAPOT, scene_file
from diffgz.defaults import DEFAULT_GAMMA, DEFAULT_SIGMA
from diffgz.pipeline import screen_space
from diffgz.raster import select_soft

STEPS = ((1e-4, 1e-2), (1e-5, 1e-3), (1e-6, 1e-4))
# name: (the field, the index perturbed; None for a scalar)
PARAMS = {
    "camera.position[0]": (lambda s: s.camera.position, 0),
    "camera.lookat[1]": (lambda s: s.camera.lookat, 1),
    "camera.fov": (lambda s: s.camera.fov, None),
    "matrices[2,0,3]": (lambda s: s.matrices, (2, 0, 3)),
    "positions[680,0,0]": (lambda s: s.mesh.positions, (680, 0, 0)),
    # Triangle 227 draws the most pixels of the hard image (333); a normal of triangle 680
    # (at the knob's pole, where the other rows' errors gather) changes no pixel.
    "normals[227,0,0]": (lambda s: s.mesh.normals, (227, 0, 0)),
}
CAMERA = ["camera.position[0]", "camera.lookat[1]", "camera.fov"]


def crowded(scene, K: int, sigma: float) -> np.ndarray:
    """(H, W) True where a pixel holds more than K candidates (a runner-up)."""
    screen, in_front = screen_space(scene)
    chosen = select_soft(
        screen, in_front, scene.width, scene.height, sigma=jnp.asarray(sigma, scene.dtype), K=K
    )
    return np.asarray(chosen.runner_up) < screen.shape[0]


def check(scene, K: int, name: str, weights, sigma: float, gamma: float) -> list[str]:
    get, index = PARAMS[name]
    more_than_K = crowded(scene, K, sigma)

    def image(t):
        x = get(scene)
        x = x + t if index is None else x.at[index].add(t)
        return diffgz.render(eqx.tree_at(get, scene, x), "soft", sigma=sigma, gamma=gamma, K=K)

    t0 = time.perf_counter()
    _, tangent = jax.jit(lambda t: jax.jvp(image, (t,), (jnp.ones_like(t),)))(jnp.asarray(0.0))
    tangent = np.asarray(tangent)
    exact = float(np.sum(weights * tangent))
    forward = jax.jit(image)
    x0 = get(scene) if index is None else get(scene)[index]
    scale = max(abs(float(x0)), 1.0)
    took = time.perf_counter() - t0
    lines = [f"K={K} {name} = {float(x0):.6g}: autodiff {exact:.8g} ({took:.0f} s with compiling)"]
    for h, tol in STEPS:
        step = h * scale
        quotient = np.asarray(forward(jnp.asarray(step)) - forward(jnp.asarray(-step))) / (2 * step)
        fd = float(np.sum(weights * quotient))
        rel = abs(fd - exact) / max(abs(exact), 1e-300)
        per_pixel = np.abs(np.sum(weights * (quotient - tangent), -1))
        worst = np.argsort(-per_pixel.ravel())[:3]
        where = ", ".join(
            f"{divmod(int(i), scene.width)}{'+' if more_than_K.flat[i] else ''} "
            f"{per_pixel.flat[i]:.3g}"
            for i in worst
        )
        verdict = "ok" if rel <= tol else "FAIL"
        lines.append(
            f"    h={h:g}: central difference {fd:.8g}, relative error {rel:.2e} "
            f"({verdict} at {tol:g}); largest pixel errors: {where}"
        )
        crowded_error = float(np.sum(per_pixel[more_than_K]))
        lines.append(
            f"      |error| summed over the {int(more_than_K.sum())} pixels with more than K "
            f"candidates {crowded_error:.3g}, over the others "
            f"{float(np.sum(per_pixel[~more_than_K])):.3g}"
        )
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--K", type=int, nargs="+", default=[4])
    parser.add_argument("--params", default="camera", help="camera, all, or names, comma-separated")
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--sigma", type=float, default=DEFAULT_SIGMA)
    parser.add_argument("--gamma", type=float, default=DEFAULT_GAMMA)
    args = parser.parse_args()
    path = scene_file(TEAPOT)
    if path is None:
        raise SystemExit("the course's data were not found (diffgz.data): this needs pot4.cam.p")
    names = {"camera": CAMERA, "all": list(PARAMS)}.get(args.params) or args.params.split(",")
    jax.config.update("jax_enable_x64", True)
    scene = diffgz.load_scene(path, dtype=jnp.float64).replace(width=args.size, height=args.size)
    weights = np.random.default_rng(0).normal(size=(args.size, args.size, 3))
    blur = f"sigma {args.sigma:g}, gamma {args.gamma:g}"
    print(f"pot4.cam.p, {args.size}x{args.size}, soft ({blur}), float64; {machine()}")
    for K in args.K:
        for name in names:
            lines = check(scene, K, name, weights, args.sigma, args.gamma)
            print("\n".join(lines), flush=True)


if __name__ == "__main__":
    main()
