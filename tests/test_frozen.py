"""The six course scenes' images against those saved from earlier code
(tests/data/frozen_images.npz, written by tests/data/freeze_images.py): hard float images
bit for bit, soft images to 1e-6. A restructuring must not move them.

Float bits depend on the machine too (tests/data/freeze_images.py), so the file holds a set
of images per machine the frozen code was rendered on, and each scene is compared with the
set of this machine: the one recorded for it (``machine()``), or the one whose hard digest
it reproduces (the first set's machine was not recorded). On a machine with no set, the
images are compared across machines instead, with a warning: hard floats to HARD_ACROSS,
soft to SOFT_ACROSS. Between the two machines recorded, the soft images differ by up to
6.2e-4 (pot4.p: the fade amplifies rounding), and by up to 1.03e-5 where a single fragment
covers a pixel fully, which is shading alone, as in a hard image (the first set has hard
digests only, so the hard floats' own difference is not known). The course's own 8-bit
images are matched on every machine by test_reference.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from data.freeze_images import NAMES, OUT, digest, machine, renders, sets

SOFT_TOLERANCE = 1e-6
HARD_ACROSS = 5e-5  # max |difference| of hard floats against another machine's set
SOFT_ACROSS = 2e-3  # ... of soft images


@pytest.fixture(scope="module")
def frozen():
    return sets(np.load(OUT))


def _this_machines(saved, name, hard):
    """The set rendered on this machine: recorded as it, else the one whose digest of
    ``name`` this hard image has; None where there is none."""
    here = machine()
    for s in saved:
        if s["machine"] == here:
            return s
    return next((s for s in saved if s["hard_sha256"][name] == digest(hard)), None)


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_images_are_those_of_the_frozen_code(name, frozen, course):
    saved = frozen
    hard, soft = renders(name)
    assert hard.shape == soft.shape == (256, 256, 3)
    same = _this_machines(saved, name, hard)
    if same is not None:
        where = f"{same['commit'][:7]}'s on {same['machine']}"
        assert digest(hard) == same["hard_sha256"][name], f"{name}: hard image differs from {where}"
        err = float(np.max(np.abs(soft - same["soft"][name])))
        assert err <= SOFT_TOLERANCE, f"{name}: soft image {err:.2e} from {where}"
        return
    warnings.warn(
        f"frozen images: none recorded on {machine()} (tests/data/freeze_images.py --add, "
        "from a commit whose images are meant); compared with other machines' to "
        f"{HARD_ACROSS:g} (hard) and {SOFT_ACROSS:g} (soft) instead of bit for bit"
    )
    others = [s for s in saved if s["hard"] is not None]
    assert others, "no saved set has hard float images to compare across machines"
    for s in others:
        hard_err = float(np.max(np.abs(hard - s["hard"][name])))
        soft_err = float(np.max(np.abs(soft - s["soft"][name])))
        where = f"{s['commit'][:7]}'s on {s['machine']}"
        assert hard_err <= HARD_ACROSS, f"{name}: hard image {hard_err:.2e} from {where}"
        assert soft_err <= SOFT_ACROSS, f"{name}: soft image {soft_err:.2e} from {where}"
