"""The XLA flags the test suite runs with (``tests/conftest.py``) against XLA's defaults:
compile and warm times of one soft and hard value-and-gradient program, float32.

    python -m bench.test_flags            # 48 and 96 px, 3 rounds
    python -m bench.test_flags --quick    # 48 px, 2 rounds

Each measurement is a new process (XLA reads its flags once, when JAX makes its CPU client),
with the compilation cache off; the two settings alternate, round by round, so that the
machine's drift falls on both. The program is the gradient of sum(image^2) over the scene
for both modes (``test_images_and_gradients_are_finite``'s) on the built-in torus. "warm" is
the fastest of 30 calls. The last line of each size: how far the two settings' images
are apart (float32 rounding).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

import numpy as np

from bench._common import machine, parse_repeats

WORKER = """
import json, os, time
import equinox as eqx, jax, jax.numpy as jnp, numpy as np
import diffgz
from diffgz.presets import default_scene

scene = default_scene({size}, {size})

def loss(s, mode):
    image = diffgz.render(s, mode)
    return jnp.sum(image**2), image

dyn, static = eqx.partition(scene, eqx.is_array)

@jax.jit
def both(d):
    s = eqx.combine(d, static)
    return {{m: eqx.filter_grad(loss, has_aux=True)(s, m) for m in ("hard", "soft")}}

t0 = time.perf_counter()
lowered = both.lower(dyn)
t1 = time.perf_counter()
compiled = lowered.compile()
t2 = time.perf_counter()
warm = []
for _ in range(30):
    t = time.perf_counter()
    out = jax.block_until_ready(compiled(dyn))
    warm.append(time.perf_counter() - t)
np.savez({path!r}, **{{m: np.asarray(out[m][1]) for m in out}})
print(json.dumps(dict(trace=t1 - t0, compile=t2 - t1, warm=min(warm))))
"""


def run(size: int, flags: str | None, path: str) -> dict:
    env = dict(os.environ, DIFFGZ_CACHE="0")
    env.pop("XLA_FLAGS", None)
    if flags:
        env["XLA_FLAGS"] = flags
    out = subprocess.run(
        [sys.executable, "-c", WORKER.format(size=size, path=path)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    rounds, quick = parse_repeats(__doc__, "48 px only, 2 rounds", full=3, few=2)
    flags = _test_flags()
    print(f"XLA's defaults against the tests' flags ({flags}), float32, {machine()}")
    header = (f"{'size':>5} {'flags':>9} {'trace s':>8} {'compile s':>10} {'warm ms':>8} "
              f"{'compile ratio':>14} {'warm ratio':>11}")  # fmt: skip
    print(header)
    print("-" * len(header))
    scratch = tempfile.mkdtemp(prefix="diffgz-flags-")
    for size in (48,) if quick else (48, 96):
        rows = {"defaults": [], "tests": []}
        images = {"defaults": [], "tests": []}
        for r in range(rounds):
            for kind, measured in rows.items():
                path = os.path.join(scratch, f"{kind}{size}_{r}.npz")
                measured.append(run(size, None if kind == "defaults" else flags, path))
                with np.load(path) as saved:
                    images[kind].append({m: saved[m] for m in saved.files})
        med = {k: {f: float(np.median([r[f] for r in v])) for f in ("trace", "compile", "warm")}
               for k, v in rows.items()}  # fmt: skip
        for kind, m in med.items():
            ratio = "" if kind == "defaults" else (
                f"{m['compile'] / med['defaults']['compile']:>14.2f} "
                f"{m['warm'] / med['defaults']['warm']:>11.2f}"
            )  # fmt: skip
            print(f"{size:>5} {kind:>9} {m['trace']:>8.2f} {m['compile']:>10.2f} "
                  f"{m['warm'] * 1e3:>8.2f} {ratio}", flush=True)  # fmt: skip
        a, b = images["defaults"][0], images["tests"][0]
        diff = ", ".join(f"{m} {np.max(np.abs(a[m] - b[m])):.1e}" for m in a)
        print(f"      largest difference between the two settings' images: {diff}")
    print(
        f"{rounds} rounds, medians; compile ratio and warm ratio: the tests' flags over the defaults"
    )


def _test_flags() -> str:
    """TEST_XLA_FLAGS as tests/conftest.py sets it (read from the file: conftest is not a
    module to import)."""
    import ast
    from pathlib import Path

    source = (Path(__file__).resolve().parents[1] / "tests" / "conftest.py").read_text()
    for node in ast.parse(source).body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "TEST_XLA_FLAGS":
            return ast.literal_eval(node.value)
    raise SystemExit("TEST_XLA_FLAGS not found in tests/conftest.py")


if __name__ == "__main__":
    main()
