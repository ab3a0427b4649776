"""The change-point test on simulated months of the paper's cell: no alarm from the
part-to-part variation and the thermal drift, and a knock named within a day.

A month is 3,000 products (100 a day for 30 days, the shop warming 0.25 K a day with its
1 K scatter, the arm, the part and the sensors growing with it). Each stationary
sensor's one point is read as the line reads it (``SimulatedCell.measure_feature``) and
put in the base frame through the sensor's true mount at the calibration, as the
calibration in force would; the flexible sensor's points need a robot move each and are
left to the store's tests (``tests/services/test_change_points.py``).

Expected false alarms: 3 months x 10 sensors x 2,800 tested products = 84,000
sensor-products; at the ARL0 of 500,000 products the test was set for, 0.17 (at the
1.6 million measured on normal deviations, 0.05). Over 30 such months (seeds 0-29,
840,000 sensor-products) none alarmed; the largest sum reached 17.2 of h = 18
(docs/dashboard.md).
"""

from __future__ import annotations

import numpy as np
import pytest

from backend.engine.change_point import CHANGED, DEFAULT_PARAMS, IN_CONTROL, sensor_cusum
from backend.sim.cell import SimulatedCell
from backend.station.config import load_station

STATION = load_station()
PER_DAY, DAYS = 100, 30
STATIONARY = [p for p in STATION.points if p.taught_pose_xyzabc is None]


def stationary_month(seed: int, knock: tuple[str, int] | None = None) -> np.ndarray:
    """Base-frame positions (products, points, 3) of the stationary points over a month;
    ``knock``: (sensor, product) knocked by 0.5 mm along its x and 0.1 deg about its y."""
    cell = SimulatedCell(STATION, seed)
    at_calibration = {name: T.copy() for name, T in cell.truth.T_base_sensor.items()}
    out = np.empty((PER_DAY * DAYS, len(STATIONARY), 3))
    for i in range(PER_DAY * DAYS):
        if knock is not None and i == knock[1]:
            cell.knock_sensor(knock[0], np.array([0.5, 0.0, 0.0]), np.array([0.0, 0.1, 0.0]))
        cell.load_product(f"M{i:05d}", seed, day=i / PER_DAY)
        for j, point in enumerate(STATIONARY):
            T = at_calibration[point.sensor]
            out[i, j] = T[:3, :3] @ cell.measure_feature(point.name) + T[:3, 3]
        cell.unload_product()
    return out


@pytest.mark.parametrize("seed", [101, 102, 103])
def test_undisturbed_months_raise_no_alarm(seed: int) -> None:
    month = stationary_month(seed)
    for j, point in enumerate(STATIONARY):
        result = sensor_cusum(month[:, [j]])
        assert result.status == IN_CONTROL, point.sensor
        assert max(np.nanmax(result.upper), np.nanmax(result.lower)) < DEFAULT_PARAMS.h


def test_a_knock_on_day_20_is_named_within_the_day() -> None:
    knocked, at = "S08", 20 * PER_DAY
    month = stationary_month(104, (knocked, at))
    flagged = {}
    for j, point in enumerate(STATIONARY):
        result = sensor_cusum(month[:, [j]])
        if result.status == CHANGED:
            flagged[point.sensor] = result
    assert list(flagged) == [knocked]
    result = flagged[knocked]
    assert result.alarm_index is not None and result.change_index is not None
    assert at <= result.alarm_index < at + PER_DAY
    assert abs(result.change_index - at) <= 10
