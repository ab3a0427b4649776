"""The robot scan plan: reachable, in the sensor's view, better conditioned than chance."""

from __future__ import annotations

import numpy as np
import pytest

from backend.engine.errors import InputError
from backend.engine.kinematics import chain_from_config
from backend.engine.robot_scan_plan import ScanPlan, plan_scans
from tests.engine.conftest import SPHERES, STATION

NOMINAL = chain_from_config(STATION.robot)
LASER_PLANE = STATION.flexible_sensor.laser_plane.as_tuple()


def test_plan_respects_the_limits_and_beats_a_random_plan(
    robot_plan: ScanPlan, random_robot_plan: ScanPlan
) -> None:
    lo, hi = NOMINAL.limits_deg[:, 0], NOMINAL.limits_deg[:, 1]
    assert np.all(robot_plan.joints_deg >= lo) and np.all(robot_plan.joints_deg <= hi)
    assert set(robot_plan.spheres) == {s.name for s in STATION.spheres}
    # The planned centres sit at the stand-off, the stripe cutting at h/R in [0.3, 0.8].
    n, d = LASER_PLANE
    h = (robot_plan.centre_sensor_mm @ n - d) / 25.0
    assert np.all((h >= 0.3 - 1e-9) & (h <= 0.8 + 1e-9))
    np.testing.assert_allclose(
        robot_plan.T_base_flange, NOMINAL.flange_poses(robot_plan.joints_deg)
    )
    assert robot_plan.condition_number < 0.7 * random_robot_plan.condition_number
    assert robot_plan.noise_amplification > random_robot_plan.noise_amplification
    assert robot_plan.expected_flange_error_mm < random_robot_plan.expected_flange_error_mm


@pytest.mark.parametrize(("n_spheres", "n_scans", "field"), [(1, 60, "spheres"), (2, 5, "n_scans")])
def test_bad_plan_arguments_name_their_field(n_spheres: int, n_scans: int, field: str) -> None:
    X0 = STATION.flexible_sensor.design_pose()
    with pytest.raises(InputError) as info:
        plan_scans(NOMINAL, X0, SPHERES[:n_spheres], LASER_PLANE, 250.0, n_scans=n_scans)
    assert info.value.field == field
    assert info.value.message
