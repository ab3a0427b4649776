"""The paper cell's sphere scan plan (backend/sim/design.py) and the hand-eye it gives."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from backend.engine import handeye
from backend.engine.frames import (
    invert,
    rotation_angle_deg,
    rotation_between_deg,
    rotvec_from_rotation,
    transform_from_rt,
    transform_from_xyzabc,
)
from backend.engine.handeye import solve_flexible
from backend.engine.sphere_fit import SphereFitOptions, sphere_centre_from_profile
from backend.sim.cell import SimParams
from backend.sim.design import KR16_2, Planner
from backend.sim.driver import SimDriver
from backend.sim.robot import RobotErrors
from backend.station.captures import capture_sphere_scans
from backend.station.config import load_station
from tests.utils.synthetic import translation_error_mm

STATION = load_station()
IDEAL = replace(
    SimParams(),
    robot=RobotErrors(
        0.0, 0.0, 0.0, compliance_rad_per_nm=(0.0,) * 6, transmission_amplitude_deg=(0.0, 0.0)
    ),
)
SEEDS = range(6)


def planned_centres(sphere_index: int) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Motions, flange poses (N, 4, 4) and the planned sphere centre in the sensor frame."""
    sphere = STATION.spheres[sphere_index]
    T_flange_sensor = STATION.flexible_sensor.design_pose()
    motions: list[str] = [p.motion for p in sphere.scan_poses]
    T = np.stack([transform_from_xyzabc(p.pose_xyzabc) for p in sphere.scan_poses])
    centre = np.append(sphere.centre_base_mm, 1.0)
    x = np.array([(invert(Ti @ T_flange_sensor) @ centre)[:3] for Ti in T])
    return motions, T, x


@pytest.mark.parametrize("sphere_index", [0, 1])
def test_plan_spreads_the_sphere_over_the_view_and_turns_about_several_axes(
    sphere_index: int,
) -> None:
    motions, T, x = planned_centres(sphere_index)
    assert motions == ["translation"] * 4 + ["rotation"] * 6
    assert all(rotation_between_deg(T[0, :3, :3], Ti[:3, :3]) < 1e-3 for Ti in T[:4])
    # Translations: spread in two directions over tens of mm (the old plan: +-15 mm).
    sv = np.linalg.svd(x[:4] - x[:4].mean(axis=0), compute_uv=False)
    assert sv[1] > 60.0
    # Rotation scans: the sphere elsewhere in the view each time, not at one spot.
    sv_rot = np.linalg.svd(x[4:] - x[4:].mean(axis=0), compute_uv=False)
    assert sv_rot[1] > 40.0
    # Rotations 25-40 deg from the translations' orientation, about axes spanning 3D.
    rel = [invert(T[0])[:3, :3] @ Ti[:3, :3] for Ti in T[4:]]
    angles = [rotation_angle_deg(Ri) for Ri in rel]
    assert min(angles) > 25.0 and max(angles) < 40.0
    axes = np.array([rotvec_from_rotation(Ri) for Ri in rel])
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    assert np.linalg.svd(axes, compute_uv=False)[2] > 0.3
    # Within the sensor's working distance (stand-off +- 60 mm) and the robot's reach.
    standoff = STATION.flexible_sensor.standoff_mm
    assert np.all(np.abs(x[:, 2] - standoff) < 60.0)
    planner = Planner(KR16_2)
    assert all(planner.reachable(Ti, -np.inf) for Ti in T)


@pytest.mark.parametrize("params", [IDEAL, SimParams()], ids=["ideal", "kinematic errors"])
def test_every_stripe_is_accepted_well_inside_the_limits(params: SimParams) -> None:
    flex = STATION.flexible_sensor
    limits = SphereFitOptions()
    for seed in SEEDS:
        driver = SimDriver(STATION, seed=seed, params=params)
        for sphere in STATION.spheres:
            for scan in capture_sphere_scans(driver, sphere.name):
                fit = sphere_centre_from_profile(
                    scan.profile_mm, sphere.radius_mm, laser_plane=flex.laser_plane.as_tuple()
                )
                ratio = fit.offset_mm / sphere.radius_mm
                assert limits.min_offset_ratio + 0.1 < ratio < limits.max_offset_ratio - 0.1
                assert fit.n_points_used > 200


def test_default_hand_eye_beats_the_paper_with_an_ideal_robot() -> None:
    """The plan lets the joint refinement beat the paper by 30 % (median), and the default,
    which keeps it only when the scans show it nearer the truth, is never the worse."""
    flex = STATION.flexible_sensor
    radius = STATION.spheres[0].radius_mm
    errors: dict[str, list[float]] = {"paper": [], "default": [], "joint": []}
    for seed in SEEDS:
        driver = SimDriver(STATION, seed=seed, params=IDEAL)
        scans = capture_sphere_scans(driver)
        centres = np.array(
            [
                sphere_centre_from_profile(
                    s.profile_mm, radius, laser_plane=flex.laser_plane.as_tuple()
                ).centre_mm
                for s in scans
            ]
        )
        T = np.stack([s.T_base_flange for s in scans])
        motions = [s.motion for s in scans]
        truth = driver.cell.truth.T_flange_flex
        for method in ("paper", "default"):
            result = solve_flexible(T, centres, motions, method)
            errors[method].append(translation_error_mm(result.T_flange_sensor, truth))
        translation = [i for i, m in enumerate(motions) if m == "translation"]
        R_F, T_F, *_ = handeye._default(T[:, :3, :3], T[:, :3, 3], centres, translation)
        errors["joint"].append(translation_error_mm(transform_from_rt(R_F, T_F), truth))
    paper, default, joint = (np.array(errors[k]) for k in ("paper", "default", "joint"))
    assert np.median(joint) < 0.7 * np.median(paper)
    assert np.all(default <= paper + 1e-9)
    assert np.median(default) < np.median(paper)
    # All well below what the robot's repeatability and the stripes' noise allow at worst.
    assert np.median(paper) < 0.25 and np.median(default) < 0.1
