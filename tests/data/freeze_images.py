"""Writes tests/data/frozen_images.npz: the six course scenes rendered by the code as it is,
for tests/test_frozen.py to compare later code against: the hard float image's SHA-256
(bit for bit) and the soft image itself (to 1e-6). Run from the project root, with the
course data found (diffgz.data):

    python tests/data/freeze_images.py

Rerun it only on purpose, when an image is meant to change, and say so in the commit.
"""

from __future__ import annotations

import hashlib
import pathlib
import subprocess

import numpy as np

import diffgz
from diffgz.data import scene_file
from diffgz.scene import load_scene

NAMES = ("pot4.cam.p", "pot4.cam.g", "pot4.p", "pot4.g", "tri.cam.p", "tri.cam.g")
OUT = pathlib.Path(__file__).with_name("frozen_images.npz")


def renders(name):
    """(hard, soft) float32 images (256, 256, 3) of the scene file ``name``, soft mode at
    its defaults."""
    scene = load_scene(scene_file(name))
    return np.asarray(diffgz.render(scene)), np.asarray(diffgz.render(scene, "soft"))


def digest(image) -> str:
    """SHA-256 of a float32 image's bytes (C order)."""
    return hashlib.sha256(np.ascontiguousarray(image, np.float32).tobytes()).hexdigest()


def main():
    git = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True)
    commit = git.stdout.strip()
    arrays = {"commit": np.array(commit)}
    for name in NAMES:
        hard, arrays[f"{name}/soft"] = renders(name)
        arrays[f"{name}/hard_sha256"] = np.array(digest(hard))
    np.savez_compressed(OUT, **arrays)
    print(f"wrote {OUT} ({OUT.stat().st_size / 1e6:.1f} MB) from {commit}")


if __name__ == "__main__":
    main()
