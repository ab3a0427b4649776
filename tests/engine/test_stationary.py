"""Stationary sensor calibration (section 3.2): Eq. 19, refinement, ambiguity, Eq. 23."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.engine.errors import InputError
from backend.engine.frames import invert
from backend.engine.homography import homography_from_points
from backend.engine.stationary import (
    extrinsics_from_homography,
    solve_stationary,
    target_pose,
    target_pose_from_image_points,
)
from tests.utils.synthetic import (
    DIST_FLEX,
    DIST_STAT,
    K_FLEX,
    K_STAT,
    hole_grid,
    look_at,
    project,
    rotation_error_deg,
    target_capture,
    translation_error_mm,
)


def solve(c, method="default", **override):
    args = dict(
        T_base_flange=c.T_base_flange,
        T_flange_flex=c.T_flange_flex,
        holes_front_mm=c.holes_front_mm,
        holes_back_mm=c.holes_back_mm,
        T_front_back=c.T_front_back,
        K_flex=K_FLEX,
        dist_flex=DIST_FLEX,
        px_flex=c.px_flex,
        K_stat=K_STAT,
        dist_stat=DIST_STAT,
        px_stat=c.px_stat,
        method=method,
    )
    args.update(override)
    return solve_stationary(**args)


@given(seed=st.integers(0, 2**32 - 1), tilt=st.floats(5.0, 40.0))
@settings(max_examples=25, deadline=None)
def test_eq19_recovers_the_pose_from_an_exact_homography(seed: int, tilt: float) -> None:
    # Seen nearly head-on, the tilt lives only in H's perspective terms, which exact
    # pixels fix to ~1e-8: the pose is then good to ~1e-5 only (seed 204 at 0.5 deg and
    # 874 mm), the planar ambiguity's conditioning. From 5 deg on it is exact to 1e-6.
    rng = np.random.default_rng(seed)
    holes = hole_grid()
    T = look_at(rng, np.array([45.0, 30.0, 0.0]), rng.uniform(150, 1000), tilt)
    px = project(T, holes, K_FLEX, np.zeros(5))
    T_est = extrinsics_from_homography(homography_from_points(holes[:, :2], px), K_FLEX)
    assert np.allclose(T_est, T, atol=1e-6)


def test_eq19_sign_rule_puts_the_target_in_front() -> None:
    rng = np.random.default_rng(1)
    holes = hole_grid()
    T = look_at(rng, np.array([45.0, 30.0, 0.0]), 300.0, 15.0)
    H = homography_from_points(holes[:, :2], project(T, holes, K_FLEX, np.zeros(5)))
    for sign in (1.0, -1.0):
        T_est = extrinsics_from_homography(sign * H, K_FLEX)
        assert T_est[2, 3] > 0
        assert np.allclose(T_est, T, atol=1e-6)


def test_eq19_orthonormalises_a_noisy_rotation() -> None:
    rng = np.random.default_rng(2)
    holes = hole_grid()
    T = look_at(rng, np.array([45.0, 30.0, 0.0]), 300.0, 15.0)
    px = project(T, holes, K_FLEX, np.zeros(5)) + rng.normal(0, 0.5, (35, 2))
    R = extrinsics_from_homography(homography_from_points(holes[:, :2], px), K_FLEX)[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)


@pytest.mark.parametrize("method", ["default", "paper"])
def test_exact_pixels_without_distortion_recover_the_truth(method) -> None:
    c = target_capture(3)
    zero = np.zeros(5)
    px_flex = project(c.T_flex_front, c.holes_front_mm, K_FLEX, zero)
    px_stat = project(c.T_sensor_back, c.holes_back_mm, K_STAT, zero)
    r = solve(c, method, dist_flex=zero, dist_stat=zero, px_flex=px_flex, px_stat=px_stat)
    assert np.allclose(r.T_base_sensor, c.T_base_sensor, atol=1e-6)
    assert np.allclose(r.T_flex_front, c.T_flex_front, atol=1e-6)
    assert np.allclose(r.T_sensor_back, c.T_sensor_back, atol=1e-6)
    assert r.reprojection_rms_px["flex"] < 1e-6 and r.reprojection_rms_px["stationary"] < 1e-6


def test_exact_distorted_pixels_recover_the_truth() -> None:
    c = target_capture(4)
    r = solve(c)
    assert np.allclose(r.T_base_sensor, c.T_base_sensor, atol=1e-6)
    assert r.warnings == ()
    # The paper's pinhole model cannot absorb the lens distortion.
    assert translation_error_mm(solve(c, "paper").T_base_sensor, c.T_base_sensor) > 0.1


def test_noisy_pixels_stay_within_bounds() -> None:
    # 0.1 px noise on 35 holes, sensors 280 and 350 mm from the target: worst of 5 seeds
    # is about 0.5 mm and 0.1 deg.
    for seed in range(5):
        c = target_capture(seed, pixel_noise=0.1)
        r = solve(c)
        assert translation_error_mm(r.T_base_sensor, c.T_base_sensor) < 1.0
        assert rotation_error_deg(r.T_base_sensor, c.T_base_sensor) < 0.2
        assert 0.05 < r.reprojection_rms_px["flex"] < 0.2
        assert 0.05 < r.reprojection_rms_px["stationary"] < 0.2


def test_eq23_chain() -> None:
    c = target_capture(5)
    r = solve(c)
    expected = (
        c.T_base_flange
        @ c.T_flange_flex
        @ r.T_flex_front
        @ invert(r.T_sensor_back @ invert(c.T_front_back))
    )
    assert np.allclose(r.T_base_sensor, expected, atol=1e-9)


def test_target_pose_from_image_points() -> None:
    c = target_capture(6)
    T, rms = target_pose_from_image_points(c.holes_front_mm, c.px_flex, K_FLEX, DIST_FLEX)
    assert np.allclose(T, c.T_flex_front, atol=1e-6)
    assert rms < 1e-6


def test_planar_ambiguity_is_checked_not_assumed() -> None:
    holes = hole_grid()
    rng = np.random.default_rng(0)
    # Close and oblique: the second planar pose fits far worse and is rejected silently.
    T = look_at(rng, np.array([45.0, 30.0, 0.0]), 280.0, 25.0)
    px = project(T, holes, K_FLEX, DIST_FLEX) + rng.normal(0, 0.1, (35, 2))
    pose = target_pose(holes, px, K_FLEX, DIST_FLEX)
    assert pose.warnings == ()
    assert pose.alternative_rms_px > 2.0 * pose.rms_px
    # Far and nearly frontal: both poses fit the noise; the answer says so.
    T = look_at(rng, np.array([45.0, 30.0, 0.0]), 3000.0, 8.0)
    px = project(T, holes, K_FLEX, DIST_FLEX) + rng.normal(0, 0.1, (35, 2))
    pose = target_pose(holes, px, K_FLEX, DIST_FLEX, field="stationary.hole_centres_px")
    assert len(pose.warnings) == 1
    assert pose.warnings[0].startswith("stationary.hole_centres_px: planar pose ambiguity")


def test_shuffled_hole_order_is_reported() -> None:
    c = target_capture(7)
    px = c.px_stat.copy()
    px[[0, 6]] = px[[6, 0]]
    r = solve(c, px_stat=px)
    assert any("fit the target poorly" in w for w in r.warnings)


def test_bad_inputs_name_their_field() -> None:
    c = target_capture(8)
    with pytest.raises(InputError, match="one \\[u, v\\] per hole") as info:
        solve(c, px_flex=c.px_flex[:-1])
    assert info.value.field == "flex.hole_centres_px"
    with pytest.raises(InputError, match="same holes") as info:
        solve(c, holes_back_mm=c.holes_back_mm[:-1])
    assert info.value.field == "target.holes_back_mm"
    with pytest.raises(InputError, match="fx, fy > 0") as info:
        solve(c, K_stat=np.diag([-1.0, 1.0, 1.0]))
    assert info.value.field == "stationary.K"
    with pytest.raises(InputError, match="dist must be") as info:
        solve(c, dist_flex=np.zeros(3))
    assert info.value.field == "flex.dist"
    with pytest.raises(InputError, match="at least 4 points"):
        solve(
            c,
            holes_front_mm=c.holes_front_mm[:3],
            holes_back_mm=c.holes_back_mm[:3],
            px_flex=c.px_flex[:3],
            px_stat=c.px_stat[:3],
        )
    line = c.holes_front_mm.copy()
    line[:, 1] = 0.0
    with pytest.raises(InputError, match="collinear") as info:
        solve(c, holes_front_mm=line, holes_back_mm=line)
    assert info.value.field == "flex.hole_centres_px"
