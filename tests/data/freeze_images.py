"""Writes tests/data/frozen_images.npz: the six course scenes rendered by the code as it is,
for tests/test_frozen.py to compare later code against: the hard float image's SHA-256
(bit for bit) and the soft image itself (to 1e-6). Run from the project root, with the
course data found (diffgz.data):

    python tests/data/freeze_images.py          # a new file: this commit, this machine
    python tests/data/freeze_images.py --add    # this machine's set beside those there

Float bits depend on the machine as well as on the code: the same commit renders other
hard bits (and soft values up to 6e-4 apart) on another CPU or build of XLA, so each set
of images records the commit and the machine it was rendered on (``machine()``), and the
test compares against the set of the machine it runs on. ``--add`` keeps the sets of other
machines. The set saved first (``set0``) has no machine recorded (it was written before
machines were); its hard digests identify it.

Rerun it only on purpose, when an image is meant to change, and say so in the commit.
"""

from __future__ import annotations

import argparse
import hashlib
import pathlib
import subprocess

import numpy as np

NAMES = ("pot4.cam.p", "pot4.cam.g", "pot4.p", "pot4.g", "tri.cam.p", "tri.cam.g")
OUT = pathlib.Path(__file__).with_name("frozen_images.npz")
UNRECORDED = "unrecorded"  # the machine of a set saved before machines were recorded


def renders(name):
    """(hard, soft) float32 images (256, 256, 3) of the scene file ``name``, soft mode at
    its defaults."""
    import diffgz
    from diffgz.data import scene_file
    from diffgz.scene import load_scene

    scene = load_scene(scene_file(name))
    return np.asarray(diffgz.render(scene)), np.asarray(diffgz.render(scene, "soft"))


def digest(image) -> str:
    """SHA-256 of a float32 image's bytes (C order)."""
    return hashlib.sha256(np.ascontiguousarray(image, np.float32).tobytes()).hexdigest()


def machine() -> str:
    """What the float bits depend on besides the code: the architecture, the CPU as LLVM
    names it (``diffgz.host.cpu``: XLA's and Numba's code generators target it), and
    jaxlib's version."""
    import jaxlib

    from diffgz.host import cpu

    return f"{cpu()}, jaxlib {jaxlib.__version__}"


def sets(frozen) -> list[dict]:
    """The saved sets of a loaded file, each {"commit", "machine", "hard_sha256": {name:
    digest}, "soft": {name: image}, "hard": {name: image} or None}."""
    out = []
    for i in range(int(frozen["sets"])):
        prefix = f"set{i}/"
        out.append(
            {
                "commit": str(frozen[f"{prefix}commit"]),
                "machine": str(frozen.get(f"{prefix}machine", UNRECORDED)),
                "hard_sha256": {n: str(frozen[f"{prefix}{n}/hard_sha256"]) for n in NAMES},
                "soft": {n: frozen[f"{prefix}{n}/soft"] for n in NAMES},
                "hard": (
                    {n: frozen[f"{prefix}{n}/hard"] for n in NAMES}
                    if f"{prefix}{NAMES[0]}/hard" in frozen
                    else None
                ),
            }
        )
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--add", action="store_true", help="add this machine's set")
    args = parser.parse_args()
    git = subprocess.run(["git", "rev-parse", "HEAD"], check=True, capture_output=True, text=True)
    commit = git.stdout.strip()
    here = machine()
    old = [s for s in sets(np.load(OUT)) if s["machine"] != here] if args.add else []
    new = {"commit": commit, "machine": here, "hard_sha256": {}, "soft": {}, "hard": {}}
    for name in NAMES:
        hard, new["soft"][name] = renders(name)
        new["hard"][name] = hard
        new["hard_sha256"][name] = digest(hard)
    arrays = {"sets": np.array(len(old) + 1)}
    for i, s in enumerate(old + [new]):
        arrays[f"set{i}/commit"] = np.array(s["commit"])
        if s["machine"] != UNRECORDED:
            arrays[f"set{i}/machine"] = np.array(s["machine"])
        for name in NAMES:
            arrays[f"set{i}/{name}/hard_sha256"] = np.array(s["hard_sha256"][name])
            arrays[f"set{i}/{name}/soft"] = s["soft"][name]
            if s["hard"] is not None:
                arrays[f"set{i}/{name}/hard"] = s["hard"][name]
    np.savez_compressed(OUT, **arrays)
    size = OUT.stat().st_size / 1e6
    kept = f"; kept {len(old)} other set(s)" if old else ""
    print(f"wrote {OUT} ({size:.1f} MB): {commit[:7]}'s images on {here}{kept}")


if __name__ == "__main__":
    main()
