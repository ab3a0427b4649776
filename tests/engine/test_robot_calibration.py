"""Robot calibration from sphere scans: identification, identifiability, the flange-pose rule.

The scans are the 40-scan plan of the station (``robot_plan``, tests/engine/conftest.py).
"""

from __future__ import annotations

from dataclasses import replace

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
