"""The peers' benchmark scene (../shared/bench/PEERS.md) in diffgz and in a vectorised numpy
z-buffer, timed side by side in one process (float32, 256 x 256).

    python -m bench.peers_scene            # 1k and 10k triangles, 20 rounds
    python -m bench.peers_scene --quick    # 5 rounds

Rows: one render ("fwd") and the value and gradient of the MSE against a target rendered
with Kd = 0.5, in Kd and Ks, through the full render ("grad"). diffgz runs each as one
compiled program (hard and soft mode), with plain ``jax.jit`` and, in the rows marked +o,
with ``jax.jit(..., compiler_options=diffgz.compiler_options())``; the numpy z-buffer
(``numpy_render``) lists the (triangle, pixel) pairs of every bounding box, keeps the
nearest per pixel with a lexsort, shades with Phong and, for "grad", adds the analytic
gradient of the MSE in Kd and Ks (the image is linear in both where it is not clamped).
Calls are interleaved, one of each per round, and the table gives medians and speed-ups
over numpy measured in the same run.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import diffgz
from bench._common import machine, parse_repeats, timed_side_by_side
from diffgz.host import compiler_options
from diffgz.presets import sphere_scene
from diffgz.pipeline import image_normals, screen_space

EYE = np.array([0.0, 0.0, -1.0], np.float32)  # E in image space


def numpy_inputs(scene):
    """Screen-space triangles, image-space normals and the shading inputs, float32."""
    f = lambda a: np.asarray(a, np.float32)  # noqa: E731
    screen, in_front = screen_space(scene)
    front = np.asarray(in_front)
    m = scene.material
    return dict(
        screen=f(screen)[front],
        normals=f(image_normals(scene))[front],
        L=f(scene.lights.direction),
        Le=f(scene.lights.color),
        Ia=f(scene.ambient),
        ka=f(m.ka),
        W=scene.width,
        H=scene.height,
    )


def numpy_raster(screen, normals, L, Le, Ia, ka, W, H):
    """Per covered pixel: flat index, and the diffuse and specular light sums (ka * Ia apart),
    so that C = ka Ia + kd diffuse + ks specular."""
    x, y, z = screen[..., 0], screen[..., 1], screen[..., 2]
    area2 = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    lo_x, hi_x = np.ceil(x.min(1)).clip(0, W - 1), np.floor(x.max(1)).clip(0, W - 1)
    lo_y, hi_y = np.ceil(y.min(1)).clip(0, H - 1), np.floor(y.max(1)).clip(0, H - 1)
    nx = np.maximum(hi_x - lo_x + 1, 0).astype(np.int64)
    ny = np.maximum(hi_y - lo_y + 1, 0).astype(np.int64)
    n = np.where(area2 != 0, nx * ny, 0)
    t = np.repeat(np.arange(len(n)), n)  # pairs from the bounding boxes
    q = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    px = (lo_x[t] + q % nx[t]).astype(np.float32)
    py = (lo_y[t] + q // nx[t]).astype(np.float32)
    X, Y = x[t], y[t]
    b = (
        np.stack(
            [
                (X[:, j] - X[:, i]) * (py - Y[:, i]) - (Y[:, j] - Y[:, i]) * (px - X[:, i])
                for i, j in ((1, 2), (2, 0), (0, 1))
            ],
            axis=1,
        )
        / area2[t, None]
    )
    inside = np.all(b >= 0, axis=1)
    t, b, pix = t[inside], b[inside], (py * W + px).astype(np.int64)[inside]
    depth = np.einsum("fk,fk->f", b, z[t])
    order = np.lexsort((depth, pix))  # by pixel, then nearest first
    first = np.ones(len(order), bool)
    first[1:] = pix[order][1:] != pix[order][:-1]
    keep = order[first]
    t, b, pix = t[keep], b[keep], pix[keep]
    N = np.einsum("fk,fkc->fc", b, normals[t])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    NL, NE = N @ L.T, N @ EYE
    lit = NL * NE[:, None] > 0  # the sign rule: both positive, or both negative (flip N)
    flip = np.where(NE < 0, -1.0, 1.0).astype(np.float32)[:, None]
    NL = NL * flip
    RE = np.clip(2 * NL * (N @ EYE)[:, None] * flip - L @ EYE, 0, 1)
    return pix, np.where(lit, NL, 0) @ Le, np.where(lit, RE, 0), lit


def numpy_render(inputs, kd, ks, spec, background=0.0):
    """The image (H, W, 3) in [0, 1] and, per covered pixel, what the gradient needs."""
    pix, diffuse, RE, lit = numpy_raster(**inputs)
    specular = np.where(lit, RE**spec, 0) @ inputs["Le"]
    C = inputs["ka"] * inputs["Ia"] + kd * diffuse + ks * specular
    image = np.full((inputs["H"] * inputs["W"], 3), background, np.float32)
    image[pix] = np.clip(C, 0, 1)
    return image.reshape(inputs["H"], inputs["W"], 3), (pix, diffuse, specular, C)


def numpy_value_and_grad(inputs, kd, ks, spec, target):
    image, (pix, diffuse, specular, C) = numpy_render(inputs, kd, ks, spec)
    r = image - target
    n = r.size
    r_pix = r.reshape(-1, 3)[pix] * ((C > 0) & (C < 1))  # the clamp passes no gradient
    return np.sum(r * r) / n, (
        2 / n * np.sum(r_pix * diffuse, 0),
        2 / n * np.sum(r_pix * specular, 0),
    )


def diffgz_calls(scene, target):
    def fwd(s, mode):
        return diffgz.render(s, mode)

    def value_and_grad(s, mode):
        def loss(kd, ks):
            image = diffgz.render(
                eqx.tree_at(lambda q: (q.material.kd, q.material.ks), s, (kd, ks)), mode
            )
            return jnp.mean((image - target) ** 2)

        return jax.value_and_grad(loss, argnums=(0, 1))(s.material.kd, s.material.ks)

    # What a user writes (a scene is a pytree), and the same with diffgz's compiler options
    # ("hard+o", "soft+o": ``diffgz.compiler_options``, the fitting's programs' options).
    jits = {"": jax.jit, "+o": functools.partial(jax.jit, compiler_options=compiler_options())}
    return {
        (mode + tag, kind): (jit(lambda s, m=mode, f=f: f(s, m)), (scene,))
        for tag, jit in jits.items()
        for mode in ("hard", "soft")
        for kind, f in (("fwd", fwd), ("grad", value_and_grad))
    }


def run(n_lat, n_lon, repeats):
    scene = sphere_scene(n_lat, n_lon)
    m = scene.material
    kd, ks, spec = (np.asarray(v, np.float32) for v in (m.kd, m.ks, m.spec))
    target = diffgz.render(eqx.tree_at(lambda s: s.material.kd, scene, jnp.full(3, 0.5)))
    inputs = numpy_inputs(scene)
    np_target = np.asarray(target)
    ours = np.asarray(diffgz.render(scene))
    mine = numpy_render(inputs, kd, ks, spec)[0]
    agree = float(np.mean(np.abs(mine - ours).max(-1) < 1e-4))
    calls = {
        ("numpy", "fwd"): (lambda: numpy_render(inputs, kd, ks, spec), ()),
        ("numpy", "grad"): (lambda: numpy_value_and_grad(inputs, kd, ks, spec, np_target), ()),
    }
    calls.update(diffgz_calls(scene, target))
    times = timed_side_by_side(list(calls.values()), repeats)
    _, (g_kd, g_ks) = calls[("hard", "grad")][0](scene)
    _, (n_kd, n_ks) = numpy_value_and_grad(inputs, kd, ks, spec, np_target)
    grad_err = float(
        np.max(np.abs(np.concatenate([g_kd - n_kd, g_ks - n_ks]))) / np.max(np.abs(n_kd))
    )
    return scene.mesh.positions.shape[0], dict(zip(calls, times)), agree, grad_err


def main():
    repeats, _ = parse_repeats(__doc__, "5 rounds instead of 20")
    print(
        f"The peers' scene, 256x256, float32, {machine()}; medians of {repeats} interleaved rounds"
    )
    header = f"{'triangles':>9} {'row':<14} {'fwd ms':>8} {'x numpy':>8} {'grad ms':>8} {'x numpy':>8} {'compile s':>10}"
    print(header + "\n" + "-" * len(header))
    for n_lat, n_lon in ((16, 32), (50, 100)):
        T, t, agree, grad_err = run(n_lat, n_lon, repeats)
        base = {kind: t[("numpy", kind)][1] for kind in ("fwd", "grad")}
        for who in ("numpy", "hard", "soft", "hard+o", "soft+o"):
            fwd, grad = t[(who, "fwd")], t[(who, "grad")]
            label = "numpy z-buffer" if who == "numpy" else f"diffgz {who}"
            compile_s = "" if who == "numpy" else f"{fwd[0]:.1f}/{grad[0]:.1f}"
            print(f"{T:>9} {label:<14} {fwd[1] * 1e3:>8.2f} {base['fwd'] / fwd[1]:>8.1f} "
                  f"{grad[1] * 1e3:>8.2f} {base['grad'] / grad[1]:>8.1f} {compile_s:>10}")  # fmt: skip
        print(
            f"{'':>9} numpy against diffgz hard: {agree:.2%} of pixels within 1e-4; "
            f"gradient in Kd, Ks within {grad_err:.1e} (relative)"
        )


if __name__ == "__main__":
    main()
