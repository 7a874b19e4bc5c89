"""Random calc data for tests: one frame of ``n`` calc bones with unit quaternions."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from axisbridge.model.calc import CalcData
from axisbridge.model.presets import CALC_BONES_21


def random_calc(n: int = 21, seed: int = 0, contact: Sequence[float] = (0.25, 1.0)) -> CalcData:
    """One frame of the first ``n`` of the 21 calc bones: X V A W normal, Q a random unit quaternion, ``contact``."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(1, n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return CalcData(
        CALC_BONES_21[:n],
        rng.normal(size=(1, n, 3)),
        rng.normal(size=(1, n, 3)),
        q,
        rng.normal(size=(1, n, 3)),
        rng.normal(size=(1, n, 3)),
        [list(contact)],
    )
