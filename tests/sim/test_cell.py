"""The simulated cell: its truths, determinism per seed, and the physics of its readings."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from backend.engine.errors import InputError
from backend.engine.frames import invert, rotation_between_deg, transform_from_xyzabc
from backend.engine.sphere_fit import sphere_centre_from_profile
from backend.sim.cell import SimParams, SimulatedCell
from backend.sim.robot import RobotErrors
from backend.sim.sensors import PAPER_HAND_EYE_PRINTED, PAPER_T_FLANGE_SENSOR
from backend.station.config import load_station

STATION = load_station().with_image_scale(0.25)


def test_flexible_truth_is_the_papers_hand_eye_on_so3() -> None:
    R = PAPER_T_FLANGE_SENSOR[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert np.abs(R - PAPER_HAND_EYE_PRINTED[:3, :3]).max() < 1e-4
    np.testing.assert_array_equal(PAPER_T_FLANGE_SENSOR[:3, 3], PAPER_HAND_EYE_PRINTED[:3, 3])
    cell = SimulatedCell(STATION, 0)
    np.testing.assert_array_equal(cell.truth.T_flange_flex, PAPER_T_FLANGE_SENSOR)


def test_same_seed_same_cell_and_products() -> None:
    a, b, c = SimulatedCell(STATION, 11), SimulatedCell(STATION, 11), SimulatedCell(STATION, 12)
    assert a.truth.as_json() == b.truth.as_json() != c.truth.as_json()
    ra, rb = a.measure_product("S-1", 4, day=3.0), b.measure_product("S-1", 4, day=3.0)
    for x, y in zip(ra.readings, rb.readings, strict=True):
        np.testing.assert_array_equal(x.p_sensor_mm, y.p_sensor_mm)
    ca, cb = a.cmm_measure("S-1", 4), b.cmm_measure("S-1", 4)
    assert list(ca) == list(cb) == [p.name for p in STATION.points]
    assert all(np.array_equal(ca[k], cb[k]) for k in ca)
    other = a.cmm_measure("S-2", 4)
    assert not np.allclose(other["P01"], ca["P01"])
    a.move_flange(STATION.stationary_sensors[0].calibration_pose())
    b.move_flange(STATION.stationary_sensors[0].calibration_pose())
    np.testing.assert_array_equal(a.capture_image("flex"), b.capture_image("flex"))
    np.testing.assert_array_equal(a.capture_profile("flex"), b.capture_profile("flex"))


def test_stationary_mounts_differ_from_design_by_millimetres() -> None:
    cell = SimulatedCell(STATION, 5)
    for sensor in STATION.stationary_sensors:
        T_true, T_design = cell.truth.T_base_sensor[sensor.name], sensor.design_pose()
        assert 0.05 < np.linalg.norm(T_true[:3, 3] - T_design[:3, 3]) < 15.0
        assert rotation_between_deg(T_true[:3, :3], T_design[:3, :3]) < 3.0


def test_part_variation_respects_the_rps_frame() -> None:
    cell = SimulatedCell(STATION, 2)
    nominal = np.array([p.nominal_work_mm for p in STATION.points])
    parts = np.array([cell.part(f"X{i}", i).points_work_mm for i in range(40)])
    for role, fixed in (("A", [1, 2]), ("B", [0, 1, 2]), ("C", [2])):
        k = [p.name for p in STATION.points].index(STATION.rps_point(role).name)
        np.testing.assert_array_equal(
            parts[:, k, fixed], np.broadcast_to(nominal[k, fixed], (40, len(fixed)))
        )
    free = parts[:, 0, :]
    assert free.std(axis=0).min() > 0.05 and free.std(axis=0).max() < 0.6
    assert np.abs(parts - nominal).max() < 2.0


def test_cmm_reads_the_free_part_to_five_microns() -> None:
    cell = SimulatedCell(STATION, 2)
    part = cell.part("X1", 1).points_work_mm
    readings = np.array(list(cell.cmm_measure("X1", 1).values()))
    assert 0.003 < np.std(readings - part) < 0.007


def test_noise_free_readings_are_the_clamped_part_in_sensor_frames() -> None:
    cell = SimulatedCell(STATION, 8, SimParams.noise_free())
    reading = cell.measure_product("N-1", 1)
    clamped = cell.load_product("N-1", 1)
    for r, p_base in zip(reading.readings, clamped.points_base_mm, strict=True):
        if r.T_base_flange is None:
            T_base_sensor = cell.truth.T_base_sensor[r.sensor]
        else:
            T_base_sensor = r.T_base_flange @ cell.truth.T_flange_flex
        p = T_base_sensor[:3, :3] @ r.p_sensor_mm + T_base_sensor[:3, 3]
        np.testing.assert_allclose(p, p_base, atol=1e-8)
        assert abs(r.p_sensor_mm[2] - 250.0) < 20.0
        # The joints reported with a flexible pose are the ones the controller's model
        # turns into that pose (the bridge posts them for a robot calibration).
        assert (r.joints_deg is None) == (r.T_base_flange is None)
        if r.joints_deg is not None:
            np.testing.assert_allclose(
                cell.robot.nominal.flange_pose(r.joints_deg), r.T_base_flange, atol=1e-9
            )
            assert len(r.as_json()["joints_deg"]) == 6
        else:
            assert "joints_deg" not in r.as_json()


def test_profiles_lie_on_the_sphere() -> None:
    cell = SimulatedCell(STATION, 4, SimParams.noise_free())
    sphere = STATION.spheres[0]
    for pose in sphere.scan_poses:
        cell.move_flange(transform_from_xyzabc(pose.pose_xyzabc))
        profile = cell.capture_profile("flex")
        seen = profile[np.isfinite(profile[:, 0])]
        assert len(seen) > 100
        T_sensor_base = invert(cell.robot.true_flange_pose() @ cell.truth.T_flange_flex)
        c = (
            T_sensor_base[:3, :3] @ cell.truth.sphere_centres_base_mm[sphere.name]
            + T_sensor_base[:3, 3]
        )
        np.testing.assert_allclose(np.linalg.norm(seen - c, axis=1), sphere.radius_mm, atol=1e-9)
        normal, d = STATION.flexible_sensor.laser_plane.as_tuple()
        np.testing.assert_allclose(seen @ normal, d, atol=1e-9)


def test_nothing_in_view_gives_empty_profiles_and_refusals() -> None:
    cell = SimulatedCell(STATION, 4)
    cell.move_flange(STATION.stationary_sensors[0].calibration_pose())
    assert np.all(np.isnan(cell.capture_profile("flex")))
    with pytest.raises(InputError) as info:
        cell.measure_feature("P01")
    assert info.value.field == "product"
    cell.load_product("Q-1", 1)
    with pytest.raises(InputError) as info:
        cell.measure_feature("P01")
    assert info.value.field == "point" and "outside" in info.value.message
    with pytest.raises(InputError) as info:
        cell.measure_feature("P99")
    assert info.value.field == "point"
    with pytest.raises(InputError) as info:
        cell.capture_image("S99")
    assert info.value.field == "sensor"


def test_shop_warms_over_the_month() -> None:
    cell = SimulatedCell(STATION, 1)
    rng = np.random.default_rng(0)
    assert cell.shop_delta_k(0.0, rng) == 0.0
    warm = [cell.shop_delta_k(30.0, rng) for _ in range(200)]
    assert np.mean(warm) == pytest.approx(30 * cell.params.temperature_trend_k_per_day, abs=0.3)


def test_shop_day_warms_the_robot_and_sensors_as_its_products_see_them() -> None:
    params = replace(SimParams(), robot=replace(RobotErrors(), joint_noise_deg=0.0))
    a, b = SimulatedCell(STATION, 3, params), SimulatedCell(STATION, 3, params)
    assert a.day is None
    delta = a.set_day(12.5)
    assert a.day == 12.5 and b.set_day(12.5) == delta
    # One scatter per calendar day: the trend of the day plus the day's own draw.
    assert a.shop_delta_k_of_day(12.0) - 12.0 * 0.25 == pytest.approx(delta - 12.5 * 0.25)
    assert a.shop_delta_k_of_day(13.0) - 13.0 * 0.25 != pytest.approx(delta - 12.5 * 0.25)
    assert a.shop_delta_k_of_day(0.0) == 0.0
    growth = delta * a.params.robot_expansion_per_k
    expected = a.truth.robot.warmed(growth, delta * a.thermal_zero_drift_deg_per_k)
    q = np.asarray(STATION.robot.home_deg, dtype=float) + 10.0
    a.move_joints(q)
    np.testing.assert_allclose(a.robot.true_flange_pose(), expected.flange_pose(q), atol=1e-9)
    # A product loaded with no day of its own is read at the shop's day; with one, at its own.
    fixed = next(p for p in STATION.points if p.taught_pose_xyzabc is None)
    sensor = a.sensors[fixed.sensor]
    a.load_product("D-1", 1)
    b.load_product("D-1", 1, day=0.0)
    np.testing.assert_allclose(
        a.measure_feature(fixed.name) - b.measure_feature(fixed.name),
        delta * sensor.thermal_drift_mm_per_k,
        atol=6 * sensor.feature_noise_mm,
    )
    with pytest.raises(InputError) as err:
        a.set_day(-1.0)
    assert err.value.field == "day"


def test_a_warm_sensor_sees_the_sphere_shifted_by_its_drift() -> None:
    params = replace(
        SimParams.noise_free(),
        sensor_thermal_drift_mm_per_k=0.015,
        temperature_trend_k_per_day=0.25,
        robot_expansion_per_k=0.0,
    )
    cold, warm = SimulatedCell(STATION, 5, params), SimulatedCell(STATION, 5, params)
    assert warm.set_day(20.0) == pytest.approx(5.0)
    sphere = STATION.spheres[0]
    flex = STATION.flexible_sensor
    fits = []
    for cell in (cold, warm):
        cell.move_flange(transform_from_xyzabc(sphere.scan_poses[0].pose_xyzabc))
        fits.append(
            sphere_centre_from_profile(
                cell.capture_profile(flex.name),
                sphere.radius_mm,
                laser_plane=flex.laser_plane.as_tuple(),
            ).centre_mm
        )
    shift = 5.0 * warm.sensors[flex.name].thermal_drift_mm_per_k
    np.testing.assert_allclose(fits[1] - fits[0], shift, atol=1e-6)
    assert cold.profile_time_s == warm.profile_time_s == pytest.approx(0.1)


def test_a_knocked_sensor_reads_its_points_through_its_moved_mount() -> None:
    cell = SimulatedCell(STATION, 8, SimParams.noise_free())
    before = cell.measure_product("K-1", 1)
    name = STATION.stationary_sensors[2].name
    T_old = cell.truth.T_base_sensor[name]
    T_new = cell.knock_sensor(name, np.array([0.5, 0.0, 0.0]), np.array([0.0, 0.1, 0.0]))
    T_delta = invert(T_old) @ T_new
    np.testing.assert_allclose(T_delta[:3, 3], [0.5, 0.0, 0.0], atol=1e-12)
    assert rotation_between_deg(T_delta[:3, :3], np.eye(3)) == pytest.approx(0.1)
    np.testing.assert_array_equal(cell.truth.T_base_sensor[name], T_new)
    after = cell.measure_product("K-1", 1)
    moved = 0
    for r0, r1 in zip(before.readings, after.readings, strict=True):
        if r0.sensor == name:
            expected = invert(T_delta)[:3, :3] @ r0.p_sensor_mm + invert(T_delta)[:3, 3]
            np.testing.assert_allclose(r1.p_sensor_mm, expected, atol=1e-9)
            moved += 1
        else:
            np.testing.assert_array_equal(r1.p_sensor_mm, r0.p_sensor_mm)
    assert moved > 0


@pytest.mark.parametrize(
    ("sensor", "translation", "rotation", "field"),
    [
        ("nope", [0.5, 0, 0], [0, 0, 0], "sensor"),
        ("flex", [0.5, 0, 0], [0, 0, 0], "sensor"),
        (None, [0.5, 0], [0, 0, 0], "translation_mm"),
        (None, [0.5, 0, 0], [0, float("nan"), 0], "rotation_deg"),
    ],
)
def test_knocking_refuses_bad_input(
    sensor: str | None, translation: list[float], rotation: list[float], field: str
) -> None:
    cell = SimulatedCell(STATION, 8, SimParams.noise_free())
    name = sensor or STATION.stationary_sensors[0].name
    with pytest.raises(InputError) as err:
        cell.knock_sensor(name, np.array(translation), np.array(rotation))
    assert err.value.field == field


def test_robot_has_a_transmission_error_by_default_and_not_when_noise_free() -> None:
    """New seeds' robots carry 2-6 mdeg of periodic transmission error per joint and
    harmonic (its own random stream: every other draw of the seed is unchanged); the
    noise-free cell and amplitude 0 have none."""
    default = SimulatedCell(STATION, 3)
    k = default.truth.robot.transmission_deg
    amplitude = np.hypot(k[:, 0::2], k[:, 1::2])
    assert np.all((amplitude >= 0.002 - 1e-12) & (amplitude <= 0.006 + 1e-12))
    off = SimulatedCell(
        STATION,
        3,
        replace(SimParams(), robot=replace(RobotErrors(), transmission_amplitude_deg=(0.0, 0.0))),
    )
    assert not np.any(off.truth.robot.transmission_deg)
    # The same robot otherwise: geometry, compliance, mounts.
    np.testing.assert_array_equal(
        off.truth.robot.T_parent_joint, default.truth.robot.T_parent_joint
    )
    np.testing.assert_array_equal(off.truth.T_flange_flex, default.truth.T_flange_flex)
    noise_free = SimulatedCell(STATION, 3, SimParams.noise_free())
    assert not np.any(noise_free.truth.robot.transmission_deg)


def test_a_part_measured_again_is_the_same_part_with_new_noise() -> None:
    """``repeat=k`` (MSA studies): the same physical part, clamped and read anew; repeat 0
    is the usual measurement, and the same repeat is the same reading."""
    cell = SimulatedCell(STATION, 5)
    first = cell.measure_product("M-1", 0, day=1.0)
    again = SimulatedCell(STATION, 5).measure_product("M-1", 0, day=1.0, repeat=0)
    for x, y in zip(first.readings, again.readings, strict=True):
        np.testing.assert_array_equal(x.p_sensor_mm, y.p_sensor_mm)
    one = cell.measure_product("M-1", 0, day=1.0, repeat=1)
    one_more = SimulatedCell(STATION, 5).measure_product("M-1", 0, day=1.0, repeat=1)
    two = cell.measure_product("M-1", 0, day=1.0, repeat=2)
    differences = []
    for a, b, b2, c in zip(
        first.readings, one.readings, one_more.readings, two.readings, strict=True
    ):
        np.testing.assert_array_equal(b.p_sensor_mm, b2.p_sensor_mm)
        differences += [np.abs(a.p_sensor_mm - b.p_sensor_mm).max(),
                        np.abs(b.p_sensor_mm - c.p_sensor_mm).max()]  # fmt: skip
    # New noise on every point; the clamping places the part anew in the fixture (up to
    # about a millimetre in the sensors' frames, which the 3-2-1 frame takes out).
    assert min(differences) > 0.0 and max(differences) < 5.0
