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
from data.freeze_images import NAMES, OUT, UNRECORDED, digest, machine, renders, sets

SOFT_TOLERANCE = 1e-6
HARD_ACROSS = 5e-5  # max |difference| of hard floats against another machine's set
SOFT_ACROSS = 2e-3  # ... of soft images


@pytest.fixture(scope="module")
def frozen():
    return sets(np.load(OUT))


def _this_machines(saved, name, hard_digest, here):
    """The set rendered on machine ``here``: recorded as it, else the one whose digest of
    ``name`` is this hard image's; None where there is none."""
    for s in saved:
        if s["machine"] == here:
            return s
    return next((s for s in saved if s["hard_sha256"][name] == hard_digest), None)


def compare(name, hard, soft, saved, here):
    """(the set compared with, or None where none is this machine's; what differs, one
    line each, empty where the images are those of the frozen code)."""
    hard_digest = digest(hard)
    same = _this_machines(saved, name, hard_digest, here)
    if same is not None:
        where = f"{same['commit'][:7]}'s on {same['machine']}"
        problems = []
        if hard_digest != same["hard_sha256"][name]:
            problems.append(f"{name}: hard image differs from {where}")
        err = float(np.max(np.abs(soft - same["soft"][name])))
        if not err <= SOFT_TOLERANCE:
            problems.append(f"{name}: soft image {err:.2e} from {where}")
        return same, problems
    others = [s for s in saved if s["hard"] is not None]
    if not others:
        return None, ["no saved set has hard float images to compare across machines"]
    problems = []
    for s in others:
        where = f"{s['commit'][:7]}'s on {s['machine']}"
        for kind, image, bound in (("hard", hard, HARD_ACROSS), ("soft", soft, SOFT_ACROSS)):
            err = float(np.max(np.abs(image - s[kind][name])))
            if not err <= bound:
                problems.append(f"{name}: {kind} image {err:.2e} from {where}")
    return None, problems


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_images_are_those_of_the_frozen_code(name, frozen, course):
    hard, soft = renders(name)
    assert hard.shape == soft.shape == (256, 256, 3)
    here = machine()
    same, problems = compare(name, hard, soft, frozen, here)
    if same is None:
        warnings.warn(
            f"frozen images: none recorded on {here} (tests/data/freeze_images.py --add, "
            "from a commit whose images are meant); compared with other machines' to "
            f"{HARD_ACROSS:g} (hard) and {SOFT_ACROSS:g} (soft) instead of bit for bit"
        )
    assert not problems, "; ".join(problems)


def test_each_machine_is_compared_with_its_own_set():
    """The choice of set and the two kinds of comparison, on made-up images."""
    rng = np.random.default_rng(0)
    hard = rng.uniform(0, 1, (4, 4, 3)).astype(np.float32)
    soft = rng.uniform(0, 1, (4, 4, 3)).astype(np.float32)
    ulp = np.nextafter(hard, np.float32(2)) - hard

    def saved_set(machine, images=True):
        return {
            "commit": "0" * 40,
            "machine": machine,
            "hard_sha256": {"s": digest(hard)},
            "soft": {"s": soft},
            "hard": {"s": hard} if images else None,
        }

    recorded, unrecorded = saved_set("m1"), saved_set(UNRECORDED, images=False)
    # This machine's set, recorded as it: bit for bit, and soft to SOFT_TOLERANCE.
    assert compare("s", hard, soft, [recorded], "m1") == (recorded, [])
    same, problems = compare("s", hard + ulp, soft, [recorded], "m1")
    assert same is recorded and problems == ["s: hard image differs from 0000000's on m1"]
    same, problems = compare("s", hard, soft + 2 * SOFT_TOLERANCE, [recorded], "m1")
    assert same is recorded and len(problems) == 1 and problems[0].startswith("s: soft image")
    assert float(problems[0].split()[3]) == pytest.approx(2 * SOFT_TOLERANCE, rel=0.05)
    # An unrecorded machine's set, found by its digest.
    assert compare("s", hard, soft, [unrecorded, recorded], "m2") == (unrecorded, [])
    # No set of this machine's: across machines, to the looser bounds, against float images.
    assert compare("s", hard + ulp, soft + 1e-4, [unrecorded, recorded], "m2") == (None, [])
    same, problems = compare("s", hard + 2 * HARD_ACROSS, soft, [unrecorded, recorded], "m2")
    assert same is None and len(problems) == 1 and problems[0].startswith("s: hard image")
    assert float(problems[0].split()[3]) == pytest.approx(2 * HARD_ACROSS, rel=0.05)
    assert compare("s", hard + ulp, soft, [unrecorded], "m2")[1] == [
        "no saved set has hard float images to compare across machines"
    ]
