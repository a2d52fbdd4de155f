"""bench.before_after --in-process: an earlier commit's diffgz loads beside this tree's, under
another name, with CPU kernels of its own, and renders."""

from __future__ import annotations

import importlib
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import diffgz
from bench.before_after import BEFORE, _importable_copy
from diffgz.presets import default_scene
from diffgz.raster import kernel

ROOT = Path(__file__).resolve().parents[1]


def _is_git_checkout() -> bool:
    if shutil.which("git") is None:
        return False
    found = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True)
    return found.returncode == 0


@pytest.mark.slow
@pytest.mark.skipif(not _is_git_checkout(), reason="needs git and a git checkout")
def test_an_earlier_commit_loads_beside_this_tree(tmp_path):
    assert "cannot read" in _importable_copy("no-such-revision", tmp_path / "x")
    assert _importable_copy("HEAD", tmp_path) == ""
    sys.path.insert(0, str(tmp_path))
    try:
        before = importlib.import_module(BEFORE)
        presets = importlib.import_module(f"{BEFORE}.presets")
        before_kernel = importlib.import_module(f"{BEFORE}.raster.kernel")
    finally:
        sys.path.remove(str(tmp_path))
    assert Path(before.__file__).resolve().is_relative_to(tmp_path.resolve())
    scene, earlier = default_scene(24, 24), presets.default_scene(24, 24)
    for mode in ("hard", "soft"):
        mine = np.asarray(diffgz.render(scene, mode))
        theirs = np.asarray(before.render(earlier, mode))
        assert theirs.shape == mine.shape == (24, 24, 3) and np.all(np.isfinite(theirs))
        # Uncommitted changes to the renderer would show here; HEAD's images are the tree's
        # to float32 rounding, and nothing wider.
        np.testing.assert_allclose(theirs, mine, atol=1e-4)
    if kernel.available:  # each side called its own kernels, registered under its own names
        assert before_kernel.registered() and all(
            n.startswith(f"{BEFORE}_") for n in before_kernel.registered()
        )
        assert not any(n.startswith(f"{BEFORE}_") for n in kernel.registered())
