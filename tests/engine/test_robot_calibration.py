"""Robot calibration from sphere scans: identification, identifiability, the flange-pose rule.

The scans are the 40-scan plan of the station (``robot_plan``, tests/engine/conftest.py).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray
from backend.engine.kinematics import chain_from_config
from backend.engine.robot_calibration import (
    IdentificationModel,
    IdentificationProblem,
    RobotCalibration,
    RobotScan,
    identifiable_subspace,
    identify_robot,
    random_work_joints,
)
from backend.engine.robot_scan_plan import ScanPlan
from backend.sim.cell import SimParams
from backend.sim.driver import SimDriver
from backend.sim.robot import KinematicModel, RobotErrors, robot_accuracy
from backend.station.captures import capture_robot_scans
from tests.engine.conftest import SPHERES, STATION
from tests.utils.synthetic import known_robot

NOMINAL = chain_from_config(STATION.robot)
FLEX = STATION.flexible_sensor
X0 = FLEX.design_pose()
PAIR = ("sphere1", "sphere2")


def synthetic_scans(
    plan_joints: FloatArray, spheres: list[str], u_true: FloatArray, model: IdentificationModel
) -> list[RobotScan]:
    """Noise-free scans of a model at parameters ``u_true``: the sensor-frame centres."""
    chain, T_fs, centres, kappa = model.unpack(u_true)
    from backend.engine.robot_calibration import _deflected_poses, gravity_terms

    G = gravity_terms(model.nominal, np.radians(plan_joints))
    T = _deflected_poses(chain, kappa, plan_joints, G) @ T_fs
    scans = []
    for q, name, Ti in zip(plan_joints, spheres, T, strict=True):
        C = centres[PAIR.index(name)]
        c = Ti[:3, :3].T @ (C - Ti[:3, 3])
        scans.append(RobotScan(name, q, c))
    return scans


def test_noise_free_identification_recovers_the_identifiable_combinations(
    robot_plan: ScanPlan,
) -> None:
    centres0 = np.array([s[1] for s in SPHERES])
    model = IdentificationModel(NOMINAL, X0, PAIR, centres0, compliance=True)
    Q = robot_plan.joints_deg
    idx = np.array([PAIR.index(s) for s in robot_plan.spheres])
    distance = float(np.linalg.norm(centres0[0] - centres0[1]))
    rng = np.random.default_rng(7)
    z_true = rng.normal(0.0, 0.3, 40)
    # A truth inside the identifiable subspace at the nominal, errors of a real robot's
    # size. The subspace depends (weakly) on the measured centres, which depend on the
    # truth: a few fixed-point rounds make the truth lie in the subspace of its own scans.
    scans = synthetic_scans(Q, robot_plan.spheres, np.zeros(model.size), model)
    for _ in range(4):
        c = np.array([s.centre_sensor_mm for s in scans])
        problem = IdentificationProblem(model, Q, idx, c, distance, 5.0)
        _, V, rank = identifiable_subspace(problem.jacobian(np.zeros(model.size)), 1e-3)
        basis = V[:, :rank]
        u_true = basis @ z_true[:rank]
        scans = synthetic_scans(Q, robot_plan.spheres, u_true, model)
    z_true = z_true[:rank]
    _, _, centres_true, _ = model.unpack(u_true)
    true_distance = float(np.linalg.norm(centres_true[0] - centres_true[1]))
    # Started from the same sphere centres, the identification holds the dropped (gauge)
    # directions where the truth has them: predictions and parameters both compare.
    cal = identify_robot(
        NOMINAL,
        scans,
        X0,
        true_distance,
        sphere_pair=PAIR,
        sphere_centres0=dict(zip(PAIR, centres0, strict=True)),
    )
    assert cal.residual_rms_mm < 1e-7
    assert len(cal.kept) == rank
    # Every identified prediction equals the truth's: flange x hand-eye over random poses.
    Qe = random_work_joints(NOMINAL, 100, 3)
    chain_t, T_fs_t, _, kappa_t = model.unpack(u_true)
    from backend.engine.robot_calibration import _deflected_poses, gravity_terms

    T_true = _deflected_poses(chain_t, kappa_t, Qe, gravity_terms(NOMINAL, np.radians(Qe))) @ T_fs_t
    T_id = cal.flange_poses_from_joints(Qe) @ cal.T_flange_sensor
    np.testing.assert_allclose(T_id[:, :3, 3], T_true[:, :3, 3], atol=1e-6)
    np.testing.assert_allclose(T_id[:, :3, :3], T_true[:, :3, :3], atol=1e-9)
    assert cal.condition_number > 1.0
    # And the projection of the identified parameters on the kept subspace is the truth's.
    theta = np.array([cal.parameters[n] for n in model.names])
    theta = np.where(model.scales == 1e-3, np.radians(theta), theta)
    u_id = theta / model.scales
    np.testing.assert_allclose(basis.T @ u_id, z_true, atol=1e-6)
    assert cal.dropped and any("sphere" in d for d in cal.dropped)


def test_simulated_cell_identification_within_bound(robot_plan: ScanPlan) -> None:
    driver = SimDriver(STATION, 2)
    skipped: list[int] = []
    scans = capture_robot_scans(driver, robot_plan, skipped)
    assert len(scans) >= len(robot_plan.spheres) - 2
    distance = driver.cell.certified_sphere_distance_mm(*PAIR)
    cal = identify_robot(NOMINAL, scans, X0, distance, sphere_pair=PAIR)
    assert cal.residual_rms_mm < 0.04
    truth = driver.cell.truth
    Q = random_work_joints(NOMINAL, 200, 5)
    model = KinematicModel.from_config(STATION.robot)
    before = robot_accuracy(truth.robot, truth.T_flange_flex, model.flange_poses(Q), X0, Q, 250.0)
    after = robot_accuracy(
        truth.robot,
        truth.T_flange_flex,
        cal.flange_poses_from_joints(Q),
        cal.T_flange_sensor,
        Q,
        250.0,
    )
    # Stated bound (docs/robot_calibration.md): working point within 0.1 mm median and
    # 0.25 mm p95 with 40 scans, from 1-3 mm before.
    assert np.median(before.point_mm) > 0.7
    assert np.median(after.point_mm) < 0.1 and np.percentile(after.point_mm, 95) < 0.25
    assert np.median(after.flange_mm) < 0.3
    # The prediction of the covariance is of the same order as what is found.
    assert 0.2 < cal.expected_point_error_mm / np.median(after.point_mm) < 5.0
    # JSON round trip keeps the corrected poses.
    again = RobotCalibration.from_json(cal.as_json())
    T = NOMINAL.flange_poses(Q[:5])
    np.testing.assert_allclose(again.corrected_flange_poses(T), cal.corrected_flange_poses(T))


def test_geometry_alone_leaves_the_compliance(robot_plan: ScanPlan) -> None:
    params = replace(SimParams(), robot=replace(RobotErrors(), joint_noise_deg=0.0))
    driver = SimDriver(STATION, 2, params)
    scans = capture_robot_scans(driver, robot_plan)
    distance = driver.cell.certified_sphere_distance_mm(*PAIR)
    rigid = identify_robot(NOMINAL, scans, X0, distance, sphere_pair=PAIR, compliance=False)
    full = identify_robot(NOMINAL, scans, X0, distance, sphere_pair=PAIR)
    assert full.residual_rms_mm < 0.5 * rigid.residual_rms_mm
    assert not any(n.startswith("k.") for n in rigid.parameters)
    assert any("k.A1" in d for d in full.dropped)  # gravity never turns A1 (vertical axis)


def _scans(n: int = 16) -> list[RobotScan]:
    rng = np.random.default_rng(0)
    return [
        RobotScan(
            PAIR[i % 2],
            rng.uniform(-30, 30, 6) + np.array([0, -90, 90, 0, 60, 0.0]),
            rng.normal(0, 5, 3),
        )
        for i in range(n)
    ]


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda s: s[:5], "scans"),
        (lambda s: [replace(x, sphere="sphere1") for x in s], "scans"),
        (lambda s: [*s[:3], replace(s[3], sphere="sphere9"), *s[4:]], "scans[3].sphere"),
        (lambda s: [*s[:2], replace(s[2], joints_deg=np.zeros(5)), *s[3:]], "scans[2].joints_deg"),
        (
            lambda s: [*s[:4], replace(s[4], joints_deg=np.full(6, np.nan)), *s[5:]],
            "scans[4].joints_deg",
        ),
        (
            lambda s: [*s[:1], replace(s[1], centre_sensor_mm=np.array([0, np.nan, 1.0])), *s[2:]],
            "scans[1].centre_sensor_mm",
        ),
        (
            lambda s: [replace(s[0], centre_sensor_mm=np.zeros((3, 1))), *s[1:]],
            "scans[0].centre_sensor_mm",
        ),
    ],
)
def test_bad_scans_name_their_field(change, field: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(InputError) as info:
        identify_robot(NOMINAL, change(_scans()), X0, 1700.0, sphere_pair=PAIR)
    assert info.value.field == field
    assert info.value.message


def test_bad_arguments_name_their_field() -> None:
    scans = _scans()
    bad_pose = X0.copy()
    bad_pose[0, 0] = np.nan
    for kwargs, field in (
        ({"T_flange_sensor0": bad_pose}, "T_flange_sensor0"),
        ({"T_flange_sensor0": np.eye(3)}, "T_flange_sensor0"),
        ({"certified_distance_mm": -1.0}, "certified_distance_mm"),
        ({"certified_distance_mm": float("nan")}, "certified_distance_mm"),
        ({"noise_mm": 0.0}, "noise_mm"),
        ({"sphere_pair": ("sphere1", "sphere1")}, "sphere_pair"),
    ):
        args = {"T_flange_sensor0": X0, "certified_distance_mm": 1700.0, **kwargs}
        pair = args.pop("sphere_pair", PAIR)
        with pytest.raises(InputError) as info:
            identify_robot(NOMINAL, scans, sphere_pair=pair, **args)  # type: ignore[arg-type]
        assert info.value.field == field
    with pytest.raises(InputError) as info:
        RobotCalibration.from_json({"nominal": NOMINAL.as_json()})
    assert info.value.field == "T_flange_sensor"


def test_flange_pose_rule_joints_else_inverse_kinematics() -> None:
    """``T_base_flange_at``: the calibrated forward kinematics of the reported joints, else
    of the nominal inverse kinematics of the reported pose; per pose when mixed."""
    chain = replace(NOMINAL, zero_offsets_deg=NOMINAL.zero_offsets_deg + 0.05)
    robot = known_robot(NOMINAL, chain, np.eye(4), kept=[])
    Q = np.array([[10.0, -80.0, 95.0, 5.0, 40.0, 20.0], [-15.0, -70.0, 100.0, -10.0, 35.0, 0.0]])
    T_rep = NOMINAL.flange_poses(Q)
    truth = chain.flange_poses(Q)
    np.testing.assert_allclose(robot.T_base_flange_at(T_rep, Q), truth, atol=1e-9)
    np.testing.assert_allclose(robot.T_base_flange_at(T_rep[0], Q[0]), truth[0], atol=1e-9)
    # Without joints the nominal inverse kinematics recovers them (A5 >= 0 branch).
    np.testing.assert_allclose(robot.T_base_flange_at(T_rep), truth, atol=1e-6)
    mixed = robot.T_base_flange_at(T_rep, [None, list(Q[1])])
    np.testing.assert_allclose(mixed, truth, atol=1e-6)
    # Joints differ from the pose's own: the joints win (the rule's first branch).
    moved = robot.T_base_flange_at(T_rep[0], Q[1])
    np.testing.assert_allclose(moved, truth[1], atol=1e-9)
    with pytest.raises(InputError) as err:
        robot.T_base_flange_at(T_rep, [None])
    assert err.value.field == "joints_deg"


# --- beyond geometry: transmission error, model selection, model mismatch (issue 20) ----


def _scans_of(
    model: IdentificationModel,
    u: FloatArray,
    Q: FloatArray,
    spheres: list[str],
    extra_rad: FloatArray | None = None,
) -> list[RobotScan]:
    """Noise-free scans of the model at ``u`` (transmission included), with an optional
    extra joint error ``extra_rad`` (N, 6) the model does not have."""
    from backend.engine.robot_calibration import (
        _deflected_poses,
        gravity_terms,
        transmission_error_rad,
    )

    chain, T_fs, centres, kappa = model.unpack(u)
    tr = model.transmission_coefficients(u)
    G = gravity_terms(model.nominal, np.radians(Q))
    if extra_rad is None:
        T = _deflected_poses(chain, kappa, Q, G, tr) @ T_fs
    else:
        # The extra error moves the joints; the model's own terms stay those of Q.
        shifted = Q + np.degrees(transmission_error_rad(Q, tr) + extra_rad)
        T = _deflected_poses(chain, kappa, shifted, G) @ T_fs
    return [
        RobotScan(name, q, Ti[:3, :3].T @ (centres[PAIR.index(name)] - Ti[:3, 3]))
        for q, name, Ti in zip(Q, spheres, T, strict=True)
    ]


def _transmission_truth(
    robot_plan: ScanPlan, z_scale: float, seed: int
) -> tuple[IdentificationModel, FloatArray, list[RobotScan], float]:
    """A truth with geometry, compliance and transmission error inside the identifiable
    subspace of the full model (fixed-point rounds as above), and its noise-free scans."""
    centres0 = np.array([s[1] for s in SPHERES])
    model = IdentificationModel(NOMINAL, X0, PAIR, centres0, True, (1, 2))
    Q = robot_plan.joints_deg
    idx = np.array([PAIR.index(s) for s in robot_plan.spheres])
    distance = float(np.linalg.norm(centres0[0] - centres0[1]))
    z = np.random.default_rng(seed).normal(0.0, z_scale, model.size)
    scans = _scans_of(model, np.zeros(model.size), Q, robot_plan.spheres)
    u_true = np.zeros(model.size)
    for _ in range(4):
        c = np.array([s.centre_sensor_mm for s in scans])
        problem = IdentificationProblem(model, Q, idx, c, distance, 5.0)
        _, V, rank = identifiable_subspace(problem.jacobian(np.zeros(model.size)), 1e-3)
        u_true = V[:, :rank] @ z[:rank]
        scans = _scans_of(model, u_true, Q, robot_plan.spheres)
    _, _, centres_true, _ = model.unpack(u_true)
    return model, u_true, scans, float(np.linalg.norm(centres_true[0] - centres_true[1]))


def test_analytic_jacobian_is_the_finite_difference_one(robot_plan: ScanPlan) -> None:
    centres0 = np.array([s[1] for s in SPHERES])
    model = IdentificationModel(NOMINAL, X0, PAIR, centres0, True, (1, 2))
    idx = np.array([PAIR.index(s) for s in robot_plan.spheres])
    problem = IdentificationProblem(
        model, robot_plan.joints_deg, idx, robot_plan.centre_sensor_mm, 1700.0, 5.0
    )
    u = np.zeros(model.size)
    J, J_fd = problem.jacobian(u), problem.jacobian_fd(u)
    assert J.shape == J_fd.shape == (3 * len(idx) + 1, model.size)
    np.testing.assert_allclose(J, J_fd, atol=1e-6 * np.abs(J_fd).max())
    # Away from the nominal the rotation vectors enter to first order only (|theta| / 2).
    u = np.random.default_rng(3).normal(0.0, 0.3, model.size)
    err = np.abs(problem.jacobian(u) - problem.jacobian_fd(u)).max()
    assert err < 2e-3 * np.abs(J_fd).max()


def test_noise_free_transmission_error_is_taken_and_recovered(robot_plan: ScanPlan) -> None:
    model, u_true, scans, distance = _transmission_truth(robot_plan, 0.3, 11)
    centres0 = np.array([s[1] for s in SPHERES])
    cal = identify_robot(
        NOMINAL,
        scans,
        X0,
        distance,
        sphere_pair=PAIR,
        sphere_centres0=dict(zip(PAIR, centres0, strict=True)),
        transmission_prior_deg=None,
    )
    families = {e["family"]: e for e in cal.model_selection}
    assert set(families) == {"transmission.1", "transmission.2"}
    for e in families.values():
        assert e["taken"] and e["identifiable"] > 0
        assert e["held_out_rms_mm_with"] < 0.98 * e["held_out_rms_mm_without"]
    # One cycle a turn alone leaves the truth's two cycles; both leave nothing.
    assert families["transmission.2"]["held_out_rms_mm_with"] < 1e-6
    assert families["transmission.1"]["held_out_rms_mm_with"] > 1e-3
    assert cal.terms == ["geometry", "compliance", "transmission.1", "transmission.2"]
    assert families["transmission.1"]["held_out_rms_mm_without"] > 0.01
    assert cal.residual_rms_mm < 1e-7 and cal.held_out_rms_mm is not None
    assert cal.held_out_rms_mm < 1e-6 and not cal.model_mismatch
    # The predictions of flange x hand-eye equal the truth's at random work poses.
    from backend.engine.robot_calibration import _deflected_poses, gravity_terms

    Qe = random_work_joints(NOMINAL, 100, 3)
    chain_t, T_fs_t, _, kappa_t = model.unpack(u_true)
    G = gravity_terms(NOMINAL, np.radians(Qe))
    T_true = _deflected_poses(chain_t, kappa_t, Qe, G, model.transmission_coefficients(u_true))
    T_id = cal.flange_poses_from_joints(Qe) @ cal.T_flange_sensor
    np.testing.assert_allclose(T_id[:, :3, 3], (T_true @ T_fs_t)[:, :3, 3], atol=1e-5)
    # The flange-pose rule and the stored form carry the transmission terms.
    again = RobotCalibration.from_json(cal.as_json())
    T_rep = NOMINAL.flange_poses(Qe[:4])
    np.testing.assert_allclose(
        again.T_base_flange_at(T_rep, Qe[:4]),
        T_id[:4] @ np.linalg.inv(cal.T_flange_sensor),
        atol=1e-9,
    )
    np.testing.assert_array_equal(again.transmission_deg, cal.transmission_deg)
    assert again.model_selection == cal.as_json()["model_selection"]
    assert np.any(cal.transmission_deg != 0.0)
    # With the default prior (5 mdeg per coefficient) the terms are still taken.
    shrunk = identify_robot(
        NOMINAL,
        scans,
        X0,
        distance,
        sphere_pair=PAIR,
        sphere_centres0=dict(zip(PAIR, centres0, strict=True)),
    )
    assert shrunk.terms == cal.terms


def test_robot_without_transmission_error_does_not_take_it(robot_plan: ScanPlan) -> None:
    """On the simulated cell's robot with its gear trains perfect (amplitude 0), the
    cross-validation refuses both transmission families: they fit the noise only."""
    params = replace(SimParams(), robot=replace(RobotErrors(), transmission_amplitude_deg=(0, 0)))
    driver = SimDriver(STATION, 2, params)
    assert not np.any(driver.cell.truth.robot.transmission_deg)
    scans = capture_robot_scans(driver, robot_plan)
    distance = driver.cell.certified_sphere_distance_mm(*PAIR)
    cal = identify_robot(NOMINAL, scans, X0, distance, sphere_pair=PAIR)
    assert [e["family"] for e in cal.model_selection] == ["transmission.1", "transmission.2"]
    for e in cal.model_selection:
        assert not e["taken"]
        assert e["held_out_rms_mm_with"] > 0.98 * e["held_out_rms_mm_without"]
        assert "not lower" in e["reason"]
    assert cal.terms == ["geometry", "compliance"]
    assert not np.any(cal.transmission_deg)
    assert not any(n.startswith("t1.") or n.startswith("t2.") for n in cal.parameters)
    # Well described: the held-out error is at the noise, no mismatch.
    assert cal.held_out_rms_mm is not None and cal.mismatch_threshold_mm is not None
    assert cal.held_out_rms_mm < cal.mismatch_threshold_mm and not cal.model_mismatch
    rank = len(cal.kept)
    dof = 3 * len(scans) * 0.8 - rank
    expected = np.sqrt(3) * 0.01 * np.sqrt(1 + rank / dof)
    assert cal.mismatch_threshold_mm == pytest.approx(1.5 * expected)


def test_mismatch_verdict_for_an_error_the_model_cannot_describe(robot_plan: ScanPlan) -> None:
    """A five-cycle-a-turn error of A2 and A3 (no family has it) leaves the held-out error
    far above the noise: the answer says so with the figure."""
    model, u_true, scans, distance = _transmission_truth(robot_plan, 0.1, 12)
    Q = robot_plan.joints_deg
    extra = np.zeros((len(Q), 6))
    extra[:, 1] = np.radians(0.01) * np.sin(5 * np.radians(Q[:, 1]))
    extra[:, 2] = np.radians(0.01) * np.cos(5 * np.radians(Q[:, 2]))
    bad = _scans_of(model, u_true, Q, robot_plan.spheres, extra)
    cal = identify_robot(NOMINAL, bad, X0, distance, sphere_pair=PAIR)
    assert cal.model_mismatch
    assert cal.held_out_rms_mm is not None and cal.mismatch_threshold_mm is not None
    assert cal.held_out_rms_mm > cal.mismatch_threshold_mm
    warning = next(w for w in cal.warnings if w.startswith("model mismatch"))
    assert f"{cal.held_out_rms_mm:.3f} mm" in warning
    # The same arm without the extra error is described: no verdict.
    good = identify_robot(NOMINAL, scans, X0, distance, sphere_pair=PAIR)
    assert not good.model_mismatch and not any("mismatch" in w for w in good.warnings)


def test_old_stored_calibration_reads_with_defaults() -> None:
    """A ``RobotCalibration.as_json`` stored before issue 20 (no transmission, selection,
    held-out or verdict fields) reads back with their defaults and the same flange poses."""
    chain = replace(NOMINAL, zero_offsets_deg=NOMINAL.zero_offsets_deg + 0.05)
    robot = known_robot(NOMINAL, chain, np.eye(4), kept=[])
    stored = robot.as_json()
    for key in (
        "transmission_deg",
        "model_selection",
        "held_out_rms_mm",
        "held_out_folds",
        "mismatch_threshold_mm",
        "model_mismatch",
    ):
        stored.pop(key)
    old = RobotCalibration.from_json(stored)
    assert old.held_out_rms_mm is None and old.mismatch_threshold_mm is None
    assert not old.model_mismatch and old.model_selection == [] and old.held_out_folds == 0
    np.testing.assert_array_equal(old.transmission_deg, np.zeros((6, 4)))
    Q = random_work_joints(NOMINAL, 5, 1)
    np.testing.assert_allclose(old.flange_poses_from_joints(Q), chain.flange_poses(Q), atol=1e-9)
    assert RobotCalibration.from_json(old.as_json()).as_json() == old.as_json()
    # dataclasses.replace keeps the new fields (a drift check's updated model).
    moved = replace(old, chain=NOMINAL)
    assert moved.held_out_rms_mm is None and moved.terms == old.terms


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("transmission_deg", [[0.0] * 4] * 5),
        ("transmission_deg", [[0.0, 0.0, float("nan"), 0.0]] * 6),
        ("model_selection", {"family": "transmission.1"}),
        ("held_out_rms_mm", "lots"),
    ],
)
def test_bad_stored_fields_name_themselves(key: str, value: object) -> None:
    robot = known_robot(NOMINAL, NOMINAL, np.eye(4), kept=[])
    stored = {**robot.as_json(), key: value}
    with pytest.raises(InputError) as info:
        RobotCalibration.from_json(stored)
    assert info.value.field in (key, "robot")
    assert info.value.message


@pytest.mark.parametrize("folds", [1, 17, 2.5, True])
def test_bad_folds_name_their_field(folds: object) -> None:
    with pytest.raises(InputError) as info:
        identify_robot(NOMINAL, _scans(), X0, 1700.0, sphere_pair=PAIR, folds=folds)  # type: ignore[arg-type]
    assert info.value.field == "folds"


def test_bad_transmission_harmonic_names_its_field() -> None:
    centres0 = np.array([s[1] for s in SPHERES])
    with pytest.raises(InputError) as info:
        IdentificationModel(NOMINAL, X0, PAIR, centres0, True, (3,))
    assert info.value.field == "transmission"


def test_one_rule_for_the_joint_corrections() -> None:
    """The robot model's transmission error and gravity deflection are one method
    (``joint_corrections_rad``): the flange poses and the drift check's scan points are the
    calibrated chain at ``Q + zero + dq`` with that ``dq``, and ``dq`` is the two terms."""
    from backend.engine.drift_check import _Problem
    from backend.engine.robot_calibration import gravity_terms, transmission_error_rad

    chain = replace(NOMINAL, zero_offsets_deg=NOMINAL.zero_offsets_deg + 0.05)
    kappa = np.zeros((6, 3))
    kappa[1] = [40.0, 25.0, 10.0]
    kappa[2] = [0.0, 30.0, 12.0]
    kappa[4, 2] = 20.0
    k = np.zeros((6, 4))
    k[0] = [0.004, -0.002, 0.0, 0.003]
    k[3] = [-0.001, 0.005, 0.002, 0.0]
    robot = replace(known_robot(NOMINAL, chain, X0, kept=[]), compliance=kappa, transmission_deg=k)
    Q = random_work_joints(NOMINAL, 20, 4)
    dq = robot.joint_corrections_rad(Q)
    G = gravity_terms(NOMINAL, np.radians(Q))
    np.testing.assert_allclose(
        dq,
        transmission_error_rad(Q, np.radians(k)) + 1e-6 * np.einsum("njk,jk->nj", G, kappa),
        rtol=0,
        atol=1e-15,
    )
    assert np.max(np.abs(dq)) > np.radians(0.004)
    T = robot.flange_poses_from_joints(Q)
    np.testing.assert_array_equal(T, chain.chain_poses(np.radians(Q + 0.05) + dq))
    # The drift check's residual at zero drift is the model's own flange pose rule.
    c = np.tile([1.0, -2.0, 300.0], (len(Q), 1))
    seen = T @ X0
    expected = np.einsum("nij,nj->ni", seen[:, :3, :3], c) + seen[:, :3, 3]
    points = _Problem(robot, Q, np.zeros((len(Q), 3)), c).points(np.zeros(10))
    np.testing.assert_allclose(points, expected, rtol=0, atol=1e-9)
    with pytest.raises(InputError) as err:
        robot.joint_corrections_rad(Q[:, :5])
    assert err.value.field == "joints_deg"


def _bench_scans(seed: int, robot_plan: ScanPlan, amplitude_deg: tuple[float, float]) -> Any:
    """The simulated cell's robot of ``seed`` (with gear trains of ``amplitude_deg``)
    scanning the plan, each centre with ``python -m bench robot``'s extra 0.03 mm RMS of
    noise (its draw 0)."""
    params = replace(
        SimParams(), robot=replace(RobotErrors(), transmission_amplitude_deg=amplitude_deg)
    )
    driver = SimDriver(STATION, seed, params)
    rng = np.random.default_rng([seed, 77])
    scans = [
        replace(s, centre_sensor_mm=s.centre_sensor_mm + rng.normal(0.0, 0.03 / np.sqrt(3), 3))
        for s in capture_robot_scans(driver, robot_plan)
    ]
    return driver, scans, driver.cell.certified_sphere_distance_mm(*PAIR)


def test_seed_4_takes_the_transmission_terms_only_when_its_gears_have_them(
    robot_plan: ScanPlan,
) -> None:
    """Cell seed 4 (the bench's robot whose geometry-only answer was worst): the same arm
    with the simulator's default gear error takes both families, each lowering the held-out
    error by more than 2 %; with perfect gears it takes neither, and its answer is then
    exactly the geometry-and-compliance model (``transmission=False``)."""
    driver, scans, distance = _bench_scans(4, robot_plan, (0.002, 0.006))
    k = driver.cell.truth.robot.transmission_deg
    amplitudes = np.hypot(k[:, 0::2], k[:, 1::2])
    assert np.all((amplitudes >= 0.002 - 1e-12) & (amplitudes <= 0.006 + 1e-12))
    geared = identify_robot(NOMINAL, scans, X0, distance, sphere_pair=PAIR, noise_mm=0.02)
    assert geared.terms == ["geometry", "compliance", "transmission.1", "transmission.2"]
    for e in geared.model_selection:
        assert e["taken"] and e["held_out_rms_mm_with"] < 0.98 * e["held_out_rms_mm_without"]
        assert e["held_out_gain_se"] > 1.0 and "standard errors" in e["reason"]
    assert np.any(geared.transmission_deg)
    driver, scans, distance = _bench_scans(4, robot_plan, (0.0, 0.0))
    assert not np.any(driver.cell.truth.robot.transmission_deg)
    plain = identify_robot(NOMINAL, scans, X0, distance, sphere_pair=PAIR, noise_mm=0.02)
    assert plain.terms == ["geometry", "compliance"]
    assert [e["taken"] for e in plain.model_selection] == [False, False]
    assert not np.any(plain.transmission_deg) and not plain.model_mismatch
    today = identify_robot(
        NOMINAL, scans, X0, distance, sphere_pair=PAIR, noise_mm=0.02, transmission=False
    )
    # The same fit (the refused families' prior rows are zero rows: rounding only).
    np.testing.assert_allclose(plain.T_flange_sensor, today.T_flange_sensor, rtol=0, atol=1e-8)
    np.testing.assert_allclose(
        plain.chain.T_parent_joint, today.chain.T_parent_joint, rtol=0, atol=1e-8
    )
    np.testing.assert_allclose(plain.compliance, today.compliance, rtol=0, atol=1e-6)
    assert plain.held_out_rms_mm == pytest.approx(today.held_out_rms_mm, abs=1e-9)


def test_a_gain_within_the_folds_scatter_takes_no_transmission_terms(
    robot_plan: ScanPlan,
) -> None:
    """Cell seed 5 with perfect gears, one draw of the bench's extra noise: one-cycle terms
    lower the held-out RMS by more than 2 % (0.0457 -> 0.0445 mm), which took them before
    the paired standard-error rule; the per-scan gain is within its standard error, so
    they are refused and the answer is the geometry-and-compliance model."""
    params = replace(SimParams(), robot=replace(RobotErrors(), transmission_amplitude_deg=(0, 0)))
    driver = SimDriver(STATION, 5, params)
    assert not np.any(driver.cell.truth.robot.transmission_deg)
    rng = np.random.default_rng([5, 77, 5])
    scans = [
        replace(s, centre_sensor_mm=s.centre_sensor_mm + rng.normal(0.0, 0.03 / np.sqrt(3), 3))
        for s in capture_robot_scans(driver, robot_plan)
    ]
    distance = driver.cell.certified_sphere_distance_mm(*PAIR)
    cal = identify_robot(NOMINAL, scans, X0, distance, sphere_pair=PAIR, noise_mm=0.02)
    one = cal.model_selection[0]
    assert one["family"] == "transmission.1" and not one["taken"]
    assert one["held_out_rms_mm_with"] < 0.98 * one["held_out_rms_mm_without"]
    assert 0.0 < one["held_out_gain_se"] < 1.0
    assert "standard errors" in one["reason"] and "within the folds' scatter" in one["reason"]
    assert cal.terms == ["geometry", "compliance"] and not np.any(cal.transmission_deg)
