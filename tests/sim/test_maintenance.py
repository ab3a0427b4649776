"""The simulated cell's maintenance: the robot-carried sensor replaced on its mount."""

from __future__ import annotations

import numpy as np
import pytest

from backend.engine.errors import InputError
from backend.engine.frames import rotation_between_deg
from backend.sim.cell import SimParams, SimulatedCell
from backend.station.config import load_station

STATION = load_station().with_image_scale(0.25)


def test_a_replaced_flexible_sensor_reads_through_its_new_hand_eye() -> None:
    cell = SimulatedCell(STATION, 8, SimParams.noise_free())
    old = cell.truth.T_flange_flex.copy()
    stationary = {k: v.copy() for k, v in cell.truth.T_base_sensor.items()}
    new = cell.replace_flexible_sensor(np.array([2.0, -1.0, 3.0]), np.array([0.5, -0.3, 0.2]))
    np.testing.assert_array_equal(cell.truth.T_flange_flex, new)
    np.testing.assert_allclose(np.linalg.inv(old) @ new @ [0, 0, 0, 1], [2.0, -1.0, 3.0, 1.0])
    assert rotation_between_deg(old[:3, :3], new[:3, :3]) == pytest.approx(
        float(np.linalg.norm([0.5, -0.3, 0.2]))
    )
    reading = cell.measure_product("N-1", 1)
    clamped = cell.load_product("N-1", 1)
    for r, p_base in zip(reading.readings, clamped.points_base_mm, strict=True):
        T = stationary[r.sensor] if r.T_base_flange is None else r.T_base_flange @ new
        np.testing.assert_allclose(T[:3, :3] @ r.p_sensor_mm + T[:3, 3], p_base, atol=1e-8)
    for name, T in stationary.items():
        np.testing.assert_array_equal(cell.truth.T_base_sensor[name], T)


@pytest.mark.parametrize(
    ("translation", "rotation", "field"),
    [
        ([1.0, 2.0], [0.0, 0.0, 0.0], "translation_mm"),
        ([1.0, np.nan, 0.0], [0.0, 0.0, 0.0], "translation_mm"),
        ([1.0, 0.0, 0.0], [0.0, 0.0, np.inf], "rotation_deg"),
        ([1.0, 0.0, 0.0], [[0.0, 0.0, 0.0]], "rotation_deg"),
    ],
)
def test_replacing_refuses_a_motion_not_three_finite_numbers(
    translation: list[float], rotation: list[float], field: str
) -> None:
    cell = SimulatedCell(STATION, 8)
    before = cell.truth.T_flange_flex.copy()
    with pytest.raises(InputError) as info:
        cell.replace_flexible_sensor(np.array(translation), np.array(rotation))
    assert info.value.field == field and "three finite numbers" in info.value.message
    np.testing.assert_array_equal(cell.truth.T_flange_flex, before)
