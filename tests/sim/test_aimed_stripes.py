"""Stripes the simulated cell renders when the flexible sensor is aimed near the sphere's
equator or so that the image border cuts the arc (``aimed_flange_pose``): each fits the
true sphere centre within 0.02 mm where the stripe fixes it, and the equator one only
within its laser plane."""

from __future__ import annotations

import numpy as np
import pytest

from backend.engine.frames import invert, transform_from_xyzabc
from backend.engine.sphere_fit import sphere_centre_from_profile
from backend.sim.cell import SimParams
from backend.sim.driver import SimDriver
from backend.sim.stripes import aimed_flange_pose
from backend.station.config import load_station

STATION = load_station()


@pytest.mark.parametrize("kind", ["cap", "equator", "partial"])
def test_aimed_stripes_fit_the_true_centre_where_they_fix_it(kind: str) -> None:
    driver = SimDriver(STATION, seed=2, params=SimParams())
    cell = driver.cell
    sensor = cell.sensor(STATION.flexible_sensor.name)
    n, _ = sensor.laser_plane
    radius = cell.sphere_radius_mm["sphere1"]
    for pose in STATION.spheres[0].scan_poses[::3]:
        T = aimed_flange_pose(cell, transform_from_xyzabc(pose.pose_xyzabc), kind)
        driver.move_to_pose(T)
        profile = driver.capture_profile(sensor.name)
        T_sensor_base = invert(cell.robot.true_flange_pose() @ cell.truth.T_flange_flex)
        truth = T_sensor_base[:3, :3] @ cell.truth.sphere_centres_base_mm["sphere1"]
        truth = truth + T_sensor_base[:3, 3]
        fit = sphere_centre_from_profile(
            profile, radius, laser_plane=sensor.laser_plane, in_plane_near_equator=True
        )
        error = fit.centre_mm - truth
        in_plane = error - (error @ n) * n
        assert np.linalg.norm(in_plane) < 0.02, (kind, error)
        if kind == "equator":
            assert not fit.offset_determined and fit.offset_mm / radius < 0.1
        else:
            assert fit.offset_determined
        if kind == "cap":
            assert np.linalg.norm(error) < 0.02 and fit.arc_span_deg > 140.0
        if kind == "partial":
            # Cut by the image border: a short arc whose offset along the normal is the
            # least certain part (its own covariance says by how much).
            assert 60.0 <= fit.arc_span_deg < 100.0
            assert fit.centre_covariance_mm2 is not None
            sd = float(np.sqrt(n @ fit.centre_covariance_mm2 @ n))
            assert abs(error @ n) < 4.0 * sd, (error, sd)
