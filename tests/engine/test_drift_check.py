"""Drift check: the plan's identifiability, recovery of a warmed truth, verdict and bounds.

The robot model in force is a known chain (the nominal with fixed errors, gravity
compliance, the station's spheres, the design hand-eye); a warmed truth is that chain
drifted (:func:`drifted_chain`) with the sensor's readings offset, and its noise-free
scans put each sphere centre exactly where the truth sees it.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from backend.engine.drift_check import (
    PARAMETERS,
    DriftPlan,
    cumulative_drift,
    drifted_chain,
    plan_drift_check,
    solve_drift_check,
)
from backend.engine.errors import InputError
from backend.engine.frames import FloatArray
from backend.engine.robot_calibration import RobotScan, random_work_joints
from tests.utils.drift import (
    FLEX,
    GROWTH,
    IN_FORCE,
    NOMINAL,
    OFFSET,
    RADII,
    STATION,
    ZEROS,
    scans_of,
    warmed,
)


@pytest.fixture(scope="module")
def plan() -> DriftPlan:
    return plan_drift_check(
        IN_FORCE,
        RADII,
        FLEX.laser_plane.as_tuple(),
        FLEX.standoff_mm,
        10,
        seed=2,
        start_deg=np.asarray(STATION.robot.home_deg, dtype=float),
        n_candidates=150,
    )


def test_plan_determines_the_whole_subset_over_both_spheres(plan: DriftPlan) -> None:
    cond = plan.conditioning
    assert len(plan.joints_deg) == 10
    assert cond.identifiable == list(PARAMETERS)
    assert cond.dropped == []
    assert cond.condition_number < 100.0
    assert min(plan.spheres.count(s) for s in RADII) >= 2
    for q in plan.joints_deg:
        assert NOMINAL.within_limits(q)
    # Where the model in force puts each sphere, the stripe cuts it at h/R in [0.35, 0.75].
    normal, d = FLEX.laser_plane.as_tuple()
    h = (plan.centre_sensor_mm @ np.asarray(normal) - d) / np.array(
        [RADII[s] for s in plan.spheres]
    )
    assert np.all((np.abs(h) >= 0.35) & (np.abs(h) <= 0.75))
    # The scans are ordered into a tour: each move goes to the nearest scan left.
    path = np.vstack([np.asarray(STATION.robot.home_deg, dtype=float), plan.joints_deg])
    for k in range(len(plan.joints_deg)):
        here, rest = path[k], path[k + 1 :]
        moves = np.max(np.abs(rest - here), axis=1)
        assert moves[0] == pytest.approx(moves.min())
    assert plan.travel_deg == pytest.approx(
        float(np.sum(np.max(np.abs(np.diff(path, axis=0)), axis=1)))
    )


def test_plan_is_deterministic_for_its_seed(plan: DriftPlan) -> None:
    again = plan_drift_check(
        IN_FORCE,
        RADII,
        FLEX.laser_plane.as_tuple(),
        FLEX.standoff_mm,
        10,
        seed=2,
        start_deg=np.asarray(STATION.robot.home_deg, dtype=float),
        n_candidates=150,
    )
    np.testing.assert_array_equal(again.joints_deg, plan.joints_deg)
    assert again.spheres == plan.spheres


def test_noise_free_scans_of_a_warmed_truth_are_recovered_exactly(plan: DriftPlan) -> None:
    truth = warmed(IN_FORCE)
    check = solve_drift_check(IN_FORCE, scans_of(truth, plan), 0.05)
    for j in range(6):
        assert check.estimate[f"A{j + 1}.zero"] == pytest.approx(ZEROS[j], abs=1e-7)
    assert check.estimate["growth"] == pytest.approx(GROWTH * 1e6, abs=1e-4)
    np.testing.assert_allclose(check.sensor_offset_mm, OFFSET, atol=1e-7)
    assert check.residual_rms_mm > 0.05 and check.verdict == "out"
    assert check.residual_max_after_mm < 1e-6
    assert check.plausible and check.reason == ""
    # The update puts the flange and the working point where the truth has them.
    Q = random_work_joints(NOMINAL, 50, 3)
    np.testing.assert_allclose(
        check.updated.flange_poses_from_joints(Q), truth.flange_poses_from_joints(Q), atol=1e-6
    )
    np.testing.assert_allclose(check.updated.T_flange_sensor, truth.T_flange_sensor, atol=1e-9)
    # Every other field of the model in force survives the update.
    for name in ("nominal", "kept", "dropped", "warnings", "residual_rms_mm"):
        assert getattr(check.updated, name) == getattr(IN_FORCE, name)
    np.testing.assert_array_equal(check.updated.compliance, IN_FORCE.compliance)
    assert check.updated.sphere_centres_base_mm is IN_FORCE.sphere_centres_base_mm


def test_the_model_in_force_itself_checks_ok(plan: DriftPlan) -> None:
    check = solve_drift_check(IN_FORCE, scans_of(IN_FORCE, plan), 0.05)
    assert check.verdict == "ok"
    assert check.residual_max_mm < 1e-9
    assert all(abs(v) < 1e-6 for v in check.estimate.values())


def test_a_model_with_transmission_terms_is_checked_with_them(plan: DriftPlan) -> None:
    """The drift check evaluates the model in force by its own rule, periodic transmission
    terms included (issue 20): without them, its own scans would read as drift."""
    k = np.zeros((6, 4))
    k[1] = [0.004, -0.002, 0.003, 0.001]
    k[2] = [-0.003, 0.005, 0.0, -0.002]
    k[4] = [0.0, 0.005, -0.002, 0.0]
    geared = replace(IN_FORCE, transmission_deg=k)
    own = solve_drift_check(geared, scans_of(geared, plan), 0.05)
    assert own.verdict == "ok" and own.residual_max_mm < 1e-9
    assert all(abs(v) < 1e-6 for v in own.estimate.values())
    truth = warmed(geared)
    check = solve_drift_check(geared, scans_of(truth, plan), 0.05)
    for j in range(6):
        assert check.estimate[f"A{j + 1}.zero"] == pytest.approx(ZEROS[j], abs=1e-7)
    assert check.residual_max_after_mm < 1e-6
    np.testing.assert_array_equal(check.updated.transmission_deg, k)
    Q = random_work_joints(NOMINAL, 50, 3)
    np.testing.assert_allclose(
        check.updated.flange_poses_from_joints(Q), truth.flange_poses_from_joints(Q), atol=1e-6
    )


def test_verdict_fires_above_the_limit(plan: DriftPlan) -> None:
    scans = scans_of(warmed(IN_FORCE, ZEROS / 10, GROWTH / 10, OFFSET / 10), plan)
    rms = solve_drift_check(IN_FORCE, scans, 1.0).residual_rms_mm
    assert 0.0 < rms < 0.1
    assert solve_drift_check(IN_FORCE, scans, rms * 1.01).verdict == "ok"
    out = solve_drift_check(IN_FORCE, scans, rms * 0.99)
    assert out.verdict == "out" and out.limit_mm == pytest.approx(rms * 0.99)
    expected = np.sqrt(np.mean(out.residuals_mm**2))
    assert out.residual_rms_mm == pytest.approx(expected)


@pytest.mark.parametrize(
    ("zeros", "growth", "offset", "words"),
    [
        (np.array([0.0, 0.15, 0.0, 0.0, 0.0, 0.0]), 0.0, np.zeros(3), "A2 zero would move"),
        (np.zeros(6), 800e-6, np.zeros(3), "grow +800 ppm"),
        (np.zeros(6), 0.0, np.array([1.5, 0.0, 0.0]), "readings would move 1.500 mm"),
    ],
)
def test_an_implausible_update_is_refused_with_its_reason(
    plan: DriftPlan, zeros: FloatArray, growth: float, offset: FloatArray, words: str
) -> None:
    check = solve_drift_check(IN_FORCE, scans_of(warmed(IN_FORCE, zeros, growth, offset), plan))
    assert not check.plausible
    assert words in check.reason and "recalibrate the robot" in check.reason


def test_cumulative_bounds_hold_against_the_identified_model(plan: DriftPlan) -> None:
    drifted = warmed(IN_FORCE, np.array([0.0, 0.0, 0.08, 0.0, 0.0, 0.0]), 0.0, np.zeros(3))
    zeros, growth = cumulative_drift(drifted, IN_FORCE)
    np.testing.assert_allclose(zeros, [0.0, 0.0, 0.08, 0.0, 0.0, 0.0], atol=1e-12)
    assert growth == pytest.approx(0.0, abs=1e-12)
    truth = warmed(drifted, np.array([0.0, 0.0, 0.04, 0.0, 0.0, 0.0]), 0.0, np.zeros(3))
    scans = scans_of(truth, plan)
    assert solve_drift_check(drifted, scans).plausible
    check = solve_drift_check(drifted, scans, reference=IN_FORCE)
    assert not check.plausible
    assert "A3 zero would be +0.1200 deg from the identified model's" in check.reason


def test_a_moved_sphere_is_not_explained_by_the_drift(plan: DriftPlan) -> None:
    centres = dict(IN_FORCE.sphere_centres_base_mm)
    centres["sphere1"] = centres["sphere1"] + np.array([0.0, 0.0, 1.0])
    check = solve_drift_check(IN_FORCE, scans_of(IN_FORCE, plan, centres), 0.05)
    assert check.verdict == "out"
    assert check.residual_rms_after_mm > 0.05
    assert not check.plausible and "does not explain the residuals" in check.reason


def test_what_the_scans_do_not_determine_is_dropped_and_held(plan: DriftPlan) -> None:
    # Three scans from one pose of each sphere: six distinct directions of ten at most.
    scans = scans_of(warmed(IN_FORCE), plan)
    one_pose = [next(s for s in scans if s.sphere == name) for name in ("sphere1", "sphere2")]
    one_pose = [one_pose[0]] * 3 + [one_pose[1]] * 3
    check = solve_drift_check(IN_FORCE, one_pose, 0.05)
    cond = check.conditioning
    assert cond.rank == 6
    assert len(cond.dropped) == len(PARAMETERS) - 6
    assert len(check.warnings) == len(cond.dropped)
    assert all(w.startswith("not identifiable from these scans, held: ") for w in check.warnings)
    assert check.residual_max_after_mm < 1e-6


def _scans(plan: DriftPlan) -> list[RobotScan]:
    return scans_of(warmed(IN_FORCE), plan)


def _bad_scan(k: int, **change: Any) -> Any:
    def apply(scans: list[RobotScan]) -> list[RobotScan]:
        scans[k] = replace(scans[k], **change)
        return scans

    return apply


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda s: s[:5], "scans"),
        (lambda s: [x for x in s if x.sphere == "sphere1"] * 3, "scans"),
        (_bad_scan(3, sphere="sphere9"), "scans[3].sphere"),
        (_bad_scan(2, joints_deg=np.zeros(5)), "scans[2].joints_deg"),
        (_bad_scan(4, joints_deg=np.full(6, np.nan)), "scans[4].joints_deg"),
        (_bad_scan(1, centre_sensor_mm=np.array([1.0, np.inf, 3.0])), "scans[1].centre_sensor_mm"),
    ],
)
def test_bad_scans_name_their_field(plan: DriftPlan, change: Any, field: str) -> None:
    with pytest.raises(InputError) as err:
        solve_drift_check(IN_FORCE, change(_scans(plan)))
    assert err.value.field == field


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"limit_mm": 0.0}, "limit_mm"),
        ({"limit_mm": float("nan")}, "limit_mm"),
        ({"zero_bound_deg": -1.0}, "zero_bound_deg"),
        ({"growth_bound_ppm": 0.0}, "growth_bound_ppm"),
        ({"offset_bound_mm": -0.1}, "offset_bound_mm"),
        ({"noise_mm": 0.0}, "noise_mm"),
    ],
)
def test_bad_arguments_name_their_field(
    plan: DriftPlan, kwargs: dict[str, float], field: str
) -> None:
    with pytest.raises(InputError) as err:
        solve_drift_check(IN_FORCE, _scans(plan), **kwargs)  # type: ignore[arg-type]
    assert err.value.field == field


def test_a_model_without_spheres_is_refused(plan: DriftPlan) -> None:
    bare = replace(IN_FORCE, sphere_centres_base_mm={})
    with pytest.raises(InputError) as err:
        solve_drift_check(bare, _scans(plan))
    assert err.value.field == "robot.sphere_centres_base_mm"
    with pytest.raises(InputError) as err:
        plan_drift_check(bare, RADII, FLEX.laser_plane.as_tuple(), FLEX.standoff_mm)
    assert err.value.field == "robot.sphere_centres_base_mm"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"n_scans": 5}, "n_scans"), ({"n_scans": 31}, "n_scans"), ({"radii": {}}, "radii_mm")],
)
def test_bad_plans_name_their_field(kwargs: dict[str, Any], field: str) -> None:
    radii = kwargs.pop("radii", RADII)
    with pytest.raises(InputError) as err:
        plan_drift_check(
            IN_FORCE,
            radii,
            FLEX.laser_plane.as_tuple(),
            FLEX.standoff_mm,
            n_candidates=20,
            **kwargs,
        )
    assert err.value.field == field


def test_drifted_chain_scales_every_link_and_moves_the_zeros() -> None:
    chain = drifted_chain(NOMINAL, ZEROS, 1e-3)
    np.testing.assert_allclose(
        chain.T_parent_joint[:, :3, 3], NOMINAL.T_parent_joint[:, :3, 3] * 1.001
    )
    np.testing.assert_allclose(chain.T_link6_flange[:3, 3], NOMINAL.T_link6_flange[:3, 3] * 1.001)
    rotations = chain.T_parent_joint[:, :3, :3]
    np.testing.assert_array_equal(rotations, NOMINAL.T_parent_joint[:, :3, :3])
    np.testing.assert_allclose(chain.zero_offsets_deg, NOMINAL.zero_offsets_deg + ZEROS)


def test_the_analytic_jacobian_is_the_residual_s_derivative(plan: DriftPlan) -> None:
    from backend.engine.drift_check import _Problem

    scans = scans_of(warmed(IN_FORCE), plan)
    Q = np.array([s.joints_deg for s in scans])
    C = np.array([IN_FORCE.sphere_centres_base_mm[s.sphere] for s in scans])
    c = np.array([s.centre_sensor_mm for s in scans])
    problem = _Problem(IN_FORCE, Q, C, c)
    u = np.array([0.3, -0.2, 0.1, 0.4, -0.3, 0.2, 0.15, 0.05, -0.02, 0.03])
    step = 1e-6
    numeric = np.column_stack(
        [
            (problem.residual(u + step * e) - problem.residual(u - step * e)) / (2 * step)
            for e in np.eye(len(u))
        ]
    )
    np.testing.assert_allclose(problem.jacobian(u), numeric, atol=1e-6)
