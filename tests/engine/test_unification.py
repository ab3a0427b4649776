"""Unification into the base and work frames (Eq. 1-2)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.engine.frames import invert, transform_points
from backend.engine.unification import (
    base_from_flexible,
    base_from_stationary,
    work_from_flexible,
    work_from_stationary,
)
from tests.utils.synthetic import random_transform


@given(seed=st.integers(0, 2**32 - 1))
@settings(max_examples=50, deadline=None)
def test_a_point_seen_by_both_sensors_unifies_to_one_work_point(seed: int) -> None:
    rng = np.random.default_rng(seed)
    T_work_base, T_base_flange, T_flange_sensor, T_base_stat = (
        random_transform(rng) for _ in range(4)
    )
    p_work = rng.uniform(-500, 500, (7, 3))
    p_base = transform_points(invert(T_work_base), p_work)
    p_flex = transform_points(invert(T_base_flange @ T_flange_sensor), p_base)
    p_stat = transform_points(invert(T_base_stat), p_base)
    assert np.allclose(base_from_flexible(T_base_flange, T_flange_sensor, p_flex), p_base)
    assert np.allclose(base_from_stationary(T_base_stat, p_stat), p_base)
    got = work_from_flexible(T_work_base, T_base_flange, T_flange_sensor, p_flex)
    assert np.allclose(got, p_work, atol=1e-8)
    assert np.allclose(work_from_stationary(T_work_base, T_base_stat, p_stat), p_work, atol=1e-8)


def test_single_points_keep_their_shape() -> None:
    T = random_transform(np.random.default_rng(1))
    assert work_from_stationary(T, np.eye(4), np.zeros(3)).shape == (3,)
    assert np.allclose(work_from_stationary(T, np.eye(4), np.zeros(3)), T[:3, 3])
