"""The station's robot scan plans, planned once for the robot calibration and plan tests."""

from __future__ import annotations

import numpy as np
import pytest

from backend.engine.kinematics import chain_from_config
from backend.engine.robot_scan_plan import ScanPlan, plan_scans
from backend.station.config import load_station

STATION = load_station()
#: The station's standard spheres as the planner and the identification take them:
#: ``(name, centre in the base frame mm, radius mm)``.
SPHERES = [
    (s.name, np.asarray(s.centre_base_mm, dtype=float), s.radius_mm) for s in STATION.spheres
]


def station_robot_plan(greedy: bool = True) -> ScanPlan:
    """40 scans of the station's two spheres from the design hand-eye (seed 1, 300
    candidates per sphere); ``greedy=False`` is the random choice a plan should beat."""
    flex = STATION.flexible_sensor
    return plan_scans(
        chain_from_config(STATION.robot),
        flex.design_pose(),
        SPHERES,
        flex.laser_plane.as_tuple(),
        flex.standoff_mm,
        40,
        seed=1,
        n_candidates=300,
        greedy=greedy,
    )


@pytest.fixture(scope="session")
def robot_plan() -> ScanPlan:
    return station_robot_plan()


@pytest.fixture(scope="session")
def random_robot_plan() -> ScanPlan:
    return station_robot_plan(greedy=False)
