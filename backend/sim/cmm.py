"""The coordinate measuring machine of section 4.3: the reference the hybrid system is
judged against.

The CMM measures a part free, at 20 C, aligned by its own RPS points (3-2-1), so it reads
each feature point in the part's work frame with an uncertainty of about 0.005 mm.
"""

from __future__ import annotations

import numpy as np

from backend.engine.frames import FloatArray
from backend.sim.panel import Part

CMM_SIGMA_MM = 0.005


def cmm_measure(
    part: Part, rng: np.random.Generator | None, sigma_mm: float = CMM_SIGMA_MM
) -> FloatArray:
    """The CMM's reading of every feature point of ``part``, work frame, mm, shape (P, 3).

    ``rng`` ``None`` gives the exact coordinates (a noise-free cell).
    """
    if rng is None or sigma_mm == 0.0:
        return part.points_work_mm.copy()
    return part.points_work_mm + rng.normal(0.0, sigma_mm, part.points_work_mm.shape)
