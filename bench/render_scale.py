"""Render time and peak memory at scale: the package's torus at 1k, 100k and 1M triangles,
rendered at 256, 1024 and 2048 pixels square (float32).

    python -m bench.render_scale                         # this checkout
    python -m bench.render_scale --against ../old        # and another checkout, side by side
    python -m bench.render_scale --sizes 1024 --triangles 1000000

Each (checkout, triangles, size) case runs in a fresh process, so that its peak resident
memory (ru_maxrss, the mesh included; "base MB" is the process before the first render) is
its own: hard render(), soft render() and the soft value + gradient of the image's mean
square in Kd and Ks, each the median of 3 warm calls after a first (compiling) call (one
warm call for 1M triangles at 1024 and 2048). With
--against, the same cases run on the other checkout's diffgz (for example the commit before
a change, in a second git worktree), one after the other, and the table gives the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve()
TRIANGLES = {1_000: (25, 20), 100_000: (250, 200), 1_000_000: (1000, 500)}  # torus grids
ROWS = ("hard", "soft", "soft grad")


def case(triangles: int, size: int) -> dict:
    """One case in this process: seconds (first call, median warm call) per row, and MB."""
    repeats = 3 if triangles * size * size < 1e11 else 1  # the 1M-triangle cases at 1024 up: 1
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np

    import diffgz
    from diffgz.presets import application4_scene, torus
    from diffgz.scene import Mesh

    n_major, n_minor = TRIANGLES[triangles]
    positions, normals = torus(n_major=n_major, n_minor=n_minor)
    mesh = Mesh(jnp.asarray(positions, jnp.float32), jnp.asarray(normals, jnp.float32))
    del positions, normals
    scene = application4_scene(mesh, size, size)
    base_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    def soft_grad(s):
        def loss(kd, ks):
            image = diffgz.render(
                eqx.tree_at(lambda q: (q.material.kd, q.material.ks), s, (kd, ks)), "soft"
            )
            return jnp.mean(image**2)

        return jax.value_and_grad(loss, argnums=(0, 1))(s.material.kd, s.material.ks)

    calls = {
        "hard": lambda s: diffgz.render(s),
        "soft": lambda s: diffgz.render(s, "soft"),
        "soft grad": soft_grad,
    }
    out = {"base_mb": base_mb}
    for name, fn in calls.items():
        if name == "soft grad":  # a grad of an eager render is traced: one program either way
            fn = eqx.filter_jit(fn)
        t0 = time.perf_counter()
        try:
            jax.block_until_ready(fn(scene))
        except Exception as err:  # an older checkout may refuse (a capacity under jit)
            out[name] = str(err).strip().splitlines()[0][:40]
            continue
        first = time.perf_counter() - t0
        warm = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(scene))
            warm.append(time.perf_counter() - t0)
        out[name] = (first, float(np.median(warm)))
    out["peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def run_case(checkout: Path | None, triangles: int, size: int, timeout: float) -> dict:
    env = dict(os.environ)
    if checkout is not None:
        env["PYTHONPATH"] = str(checkout.resolve()) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, str(HERE), "--case", str(triangles), str(size)]
    try:
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"over {timeout:.0f} s"}
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        return {"error": last[:60]}
    return json.loads(done.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--against", type=Path, help="another checkout, run side by side")
    parser.add_argument(
        "--triangles", type=int, nargs="+", default=list(TRIANGLES), choices=list(TRIANGLES)
    )
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 1024, 2048])
    parser.add_argument("--timeout", type=float, default=900, help="seconds per case")
    parser.add_argument("--case", type=int, nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        print(json.dumps(case(*args.case)))
        return
    import diffgz
    from diffgz.host import describe

    print(f"diffgz at scale: the torus, float32, {describe()}; warm seconds, peak resident MB")
    checkouts = [("this", None)] + ([(str(args.against), args.against)] if args.against else [])
    print("this: " + str(Path(diffgz.__file__).parent.parent))
    header = f"{'checkout':<10} {'triangles':>9} {'size':>5} " + " ".join(
        f"{r + ' s':>11}" for r in ROWS
    )
    header += f" {'peak MB':>8} {'base MB':>8}"
    print(header + "\n" + "-" * len(header))
    for triangles in args.triangles:
        for size in args.sizes:
            results = [
                (label, run_case(path, triangles, size, args.timeout)) for label, path in checkouts
            ]
            for label, r in results:
                if "error" in r:
                    print(f"{label[:10]:<10} {triangles:>9} {size:>5} failed: {r['error']}")
                    continue
                cells = " ".join(
                    f"{r[row][1]:>11.3f}" if isinstance(r[row], list) else f"{'failed':>11}"
                    for row in ROWS
                )
                print(
                    f"{label[:10]:<10} {triangles:>9} {size:>5} {cells} {r['peak_mb']:>8.0f} "
                    f"{r['base_mb']:>8.0f}"
                )
            if len(results) == 2 and not any("error" in r for _, r in results):
                (_, new), (old_label, old) = results
                ratios = " ".join(
                    f"{old[row][1] / new[row][1]:>10.2f}x"
                    if isinstance(old[row], list) and isinstance(new[row], list)
                    else f"{'':>11}"
                    for row in ROWS
                )
                print(f"{'speed-up':<10} {triangles:>9} {size:>5} {ratios}")
                for row in ROWS:
                    if not isinstance(old[row], list):
                        print(f"{'':<10} {'':>9} {'':>5} {old_label}: {row} failed: {old[row]}")


if __name__ == "__main__":
    main()
