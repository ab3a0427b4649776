"""The target's hole centres found in stationary captures, against the simulator's truth."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray
from backend.sim.cell import SimParams
from backend.sim.driver import SimDriver
from backend.sim.render import true_hole_centres_px
from backend.station.captures import StationaryCapture, capture_stationary, find_target_holes
from backend.station.config import load_station

STATION = load_station().with_image_scale(0.25)
#: Two stationary sensors: the answer is one entry per capture, keyed by its sensor.
SENSORS = [s.name for s in STATION.stationary_sensors[:2]]
#: Without noise the rendered holes are exact to the anti-aliasing.
NOISE_FREE = replace(SimParams.noise_free(), image_supersample=4)


def _true_centres_px(
    driver: SimDriver, sensor: str, holes_mm: Sequence[Sequence[float]]
) -> FloatArray:
    """Where the holes of the face ``sensor`` sees project, raw pixels (robot where it is)."""
    config = STATION.sensor(sensor)
    T_sensor_face = driver.cell.target_face_pose(sensor)
    return true_hole_centres_px(
        config.K_array(), config.dist_array(), T_sensor_face, np.asarray(holes_mm, dtype=float)
    )


@pytest.fixture(scope="module")
def captured() -> tuple[list[StationaryCapture], dict[str, tuple[FloatArray, FloatArray]]]:
    """Captures of a seeded cell and, per sensor, the true front- and back-face centres."""
    driver = SimDriver(STATION, 5, NOISE_FREE)
    flex, target = STATION.flexible_sensor.name, STATION.target
    captures, truth = [], {}
    for sensor in SENSORS:
        captures.append(capture_stationary(driver, sensor))
        truth[sensor] = (
            _true_centres_px(driver, flex, target.holes_front_mm),
            _true_centres_px(driver, sensor, target.holes_back_mm),
        )
    return captures, truth


def test_hole_centres_are_the_true_ones(
    captured: tuple[list[StationaryCapture], dict[str, tuple[FloatArray, FloatArray]]],
) -> None:
    captures, truth = captured
    found = find_target_holes(STATION, captures)
    assert sorted(found) == sorted(SENSORS)
    n_holes = STATION.target.rows * STATION.target.cols
    for sensor, (front_px, back_px) in truth.items():
        assert found[sensor].px_flex.shape == found[sensor].px_stationary.shape == (n_holes, 2)
        np.testing.assert_allclose(found[sensor].px_flex, front_px, atol=0.05)
        np.testing.assert_allclose(found[sensor].px_stationary, back_px, atol=0.05)


@pytest.mark.parametrize(
    ("spoil", "field", "message"),
    [
        ({"flex_image": np.zeros((240, 320), np.uint8)}, "flex.image", "hole-like blobs"),
        ({"stationary_image": np.zeros((240, 320), np.float32)}, "stationary.image", "8-bit"),
        ({"sensor": "S99"}, "sensor", "no sensor 'S99'"),
    ],
)
def test_a_bad_capture_names_its_field(
    captured: tuple[list[StationaryCapture], dict[str, tuple[FloatArray, FloatArray]]],
    spoil: dict[str, Any],
    field: str,
    message: str,
) -> None:
    bad = replace(captured[0][0], **spoil)
    with pytest.raises(InputError, match=message) as info:
        find_target_holes(STATION, [captured[0][1], bad])
    assert info.value.field == field
