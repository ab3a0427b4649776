"""The simulated cell as a StationDriver: the checks every driver passes
(tests/station/test_drivers.py), on the simulator itself."""

from __future__ import annotations

import numpy as np
import pytest

from backend.sim.driver import SimDriver
from backend.station.driver import StationDriver
from tests.station.test_drivers import (
    PARAMS,
    SEED,
    STATION,
    Session,
    assert_gives_the_session,
    assert_is_the_station_driver,
    assert_refuses_what_the_cell_cannot_do,
    record_session,
)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Session:
    return record_session(tmp_path_factory.mktemp("recording"))


@pytest.fixture
def sim() -> tuple[StationDriver, StationDriver]:
    """A fresh cell of the recording's seed, the recording's product in the fixture; it
    drives both the calibration and the product."""
    driver = SimDriver(STATION, SEED, PARAMS)
    driver.load_product("R-1", 1)
    return driver, driver


def test_the_simulator_is_a_station_driver(sim: tuple[StationDriver, StationDriver]) -> None:
    assert_is_the_station_driver(sim)


def test_the_simulator_gives_the_recorded_session(
    sim: tuple[StationDriver, StationDriver], recorded: Session
) -> None:
    assert_gives_the_session(sim, recorded)


def test_the_simulator_refuses_what_the_cell_cannot_do(
    sim: tuple[StationDriver, StationDriver],
) -> None:
    assert_refuses_what_the_cell_cannot_do(sim)


def test_the_simulator_reads_back_the_joints_it_moved_to() -> None:
    sim = SimDriver(STATION, 2, PARAMS)
    q = np.array(STATION.robot.home_deg, dtype=float) + np.array([-8, 4, 3, 5, -6, 12])
    sim.move_to_joints(q)
    np.testing.assert_allclose(sim.read_joints(), q)
