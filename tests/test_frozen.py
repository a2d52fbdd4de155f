"""The six course scenes' images against those saved from earlier code
(tests/data/frozen_images.npz, written by tests/data/freeze_images.py): hard float images
bit for bit, soft images to 1e-6. A restructuring must not move them."""

from __future__ import annotations

import numpy as np
import pytest


from data.freeze_images import NAMES, OUT, digest, renders

SOFT_TOLERANCE = 1e-6


@pytest.fixture(scope="module")
def frozen():
    return np.load(OUT)


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_images_are_those_of_the_frozen_code(name, frozen, course):
    hard, soft = renders(name)
    commit = str(frozen["commit"])[:7]
    saved_digest = str(frozen[f"{name}/hard_sha256"])
    assert digest(hard) == saved_digest, f"{name}: hard image differs from {commit}'s"
    saved = frozen[f"{name}/soft"]
    assert soft.shape == saved.shape == (256, 256, 3)
    err = float(np.max(np.abs(soft - saved)))
    assert err <= SOFT_TOLERANCE, f"{name}: soft image {err:.2e} from {commit}'s"
