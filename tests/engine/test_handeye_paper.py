"""The paper's hand-eye steps (Eq. 10-14) on exact scans; the checks are tested through
``solve_flexible`` in test_handeye.py."""

from __future__ import annotations

import numpy as np

from backend.engine.handeye_paper import (
    eq11_spread,
    paper_rotation,
    paper_translation,
    translation_rotation,
)
from tests.utils.synthetic import sphere_scans

EXACT = sphere_scans(seed=3)  # 4 translation scans, then 6 rotation scans
R = EXACT.T_base_flange[:, :3, :3]
t = EXACT.T_base_flange[:, :3, 3]
x = EXACT.centres_sensor_mm


def test_paper_steps_match_equations_10_to_14() -> None:
    R_F = paper_rotation(R[0], t[:4], x[:4])
    assert np.allclose(R_F, EXACT.T_flange_sensor[:3, :3], atol=1e-9)
    assert np.isclose(np.linalg.det(R_F), 1.0)
    T_F = paper_translation(R[4:], t[4:], x[4:], R_F)
    assert np.allclose(T_F, EXACT.T_flange_sensor[:3, 3], atol=1e-8)


def test_least_squares_eq9_works_from_three_translation_scans() -> None:
    # Eq. 11 as printed drops scan 1: three scans leave one direction (spread 0) ...
    assert eq11_spread(x[:3]) < 1e-9
    # ... the Procrustes form of Eq. 9 keeps it and fixes R_F from the same three.
    R_F = translation_rotation(R[0], t[:3], x[:3])
    assert np.allclose(R_F, EXACT.T_flange_sensor[:3, :3], atol=1e-9)
