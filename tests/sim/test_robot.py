"""KR16-2 kinematics, the controller's nominal reports, and one robot's real errors."""

from __future__ import annotations

import numpy as np
import pytest

from backend.engine.errors import InputError
from backend.engine.frames import transform_from_xyzabc
from backend.sim.robot import KinematicModel, MotionTime, RobotErrors, SimRobot
from backend.station.config import load_station

STATION = load_station()
NOMINAL = KinematicModel.from_config(STATION.robot)
HOME = np.asarray(STATION.robot.home_deg, dtype=float)
TAUGHT = [
    transform_from_xyzabc(p.taught_pose_xyzabc) for p in STATION.points if p.taught_pose_xyzabc
]


def robot(seed: int, errors: RobotErrors | None = None) -> SimRobot:
    e = errors or RobotErrors()
    rng = np.random.default_rng(seed)
    true = NOMINAL.with_errors(
        rng, e.link_sigma_mm, e.origin_angle_sigma_deg, e.zero_sigma_deg
    ).with_compliance(np.asarray(e.compliance_rad_per_nm), np.asarray(e.masses_kg))
    return SimRobot(NOMINAL, true, e.joint_noise_deg, np.random.default_rng([seed, 1]), HOME)


def test_home_pose_of_the_kr16_chain() -> None:
    # Upper arm up (680), forearm forward (670 + 158 to the flange, 35 below A3), tool down.
    T = NOMINAL.flange_pose(HOME)
    np.testing.assert_allclose(T[:3, 3], [260 + 670, 0, 675 + 680 - 35 - 158], atol=1e-9)
    np.testing.assert_allclose(T[:3, :3], np.diag([-1.0, 1.0, -1.0]), atol=1e-12)


def test_inverse_kinematics_round_trip() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = np.array(
            [
                rng.uniform(-90, 90),
                rng.uniform(-110, -40),
                rng.uniform(40, 120),
                rng.uniform(-90, 90),
                rng.uniform(20, 100),
                rng.uniform(-90, 90),
            ]
        )
        T = NOMINAL.flange_pose(q)
        q_back = NOMINAL.inverse(T, HOME)
        np.testing.assert_allclose(NOMINAL.flange_pose(q_back), T, atol=1e-8)
        np.testing.assert_allclose(q_back, q, atol=1e-6)


def test_unreachable_pose_is_refused() -> None:
    with pytest.raises(InputError) as info:
        NOMINAL.inverse(transform_from_xyzabc([3000, 0, 500, 0, 0, 0]), HOME)
    assert info.value.field == "T_base_flange"
    with pytest.raises(InputError) as info:
        robot(0).move_joints(np.array([0, 60, 0, 0, 0, 0.0]))
    assert info.value.field == "joints_deg"


def test_controller_reports_the_nominal_pose_of_the_commanded_joints() -> None:
    arm = robot(1)
    for T in TAUGHT[:5]:
        arm.move_flange(T)
        np.testing.assert_allclose(arm.reported_flange_pose(), T, atol=1e-8)
        assert np.linalg.norm(arm.true_flange_pose()[:3, 3] - T[:3, 3]) > 0.1


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_absolute_error_is_millimetres(seed: int) -> None:
    arm = robot(seed)
    errors = np.array([arm.absolute_error_mm(T) for T in TAUGHT])
    assert 0.7 < errors.mean() < 3.5
    assert errors.max() < 5.0


def test_repeatability_is_a_few_hundredths() -> None:
    arm = robot(4)
    reached = []
    for _ in range(40):
        arm.move_joints(HOME)
        arm.move_flange(TAUGHT[10])
        reached.append(arm.true_flange_pose()[:3, 3])
    spread = np.linalg.norm(np.array(reached) - np.mean(reached, axis=0), axis=1)
    assert 0.002 < spread.max() < 0.06


def test_perfect_robot_and_determinism() -> None:
    perfect = robot(5, RobotErrors(0.0, 0.0, 0.0, 0.0, 0.0, (0.0,) * 6))
    perfect.move_flange(TAUGHT[0])
    np.testing.assert_allclose(perfect.true_flange_pose(), TAUGHT[0], atol=1e-8)
    a, b = robot(6), robot(6)
    for T in TAUGHT[:3]:
        a.move_flange(T)
        b.move_flange(T)
        np.testing.assert_array_equal(a.true_flange_pose(), b.true_flange_pose())
    c = robot(7)
    c.move_flange(TAUGHT[2])
    assert not np.allclose(c.true_flange_pose(), a.true_flange_pose())


def test_thermal_growth_lengthens_the_arm() -> None:
    arm = robot(8, RobotErrors(0.0, 0.0, 0.0, 0.0, 0.0, (0.0,) * 6))
    arm.move_joints(HOME)
    cold = arm.true_flange_pose()[:3, 3]
    arm.set_thermal_state(1e-4, np.zeros(6))
    warm = arm.true_flange_pose()[:3, 3]
    np.testing.assert_allclose(warm - [0, 0, 0], cold * (1 + 1e-4), atol=1e-9)


def test_gravity_bends_the_arm_down() -> None:
    q = np.array([0.0, -45.0, 45.0, 0.0, 45.0, 0.0])
    torques = NOMINAL.with_compliance(np.zeros(6), np.array([25.0, 30.0, 12.0])).gravity_torques_nm(
        np.radians(q)
    )
    # Upper arm leaning forward: A2 and A3 carry the arm's weight; A1 (vertical axis) none.
    assert torques[0] == pytest.approx(0.0, abs=1e-9)
    assert torques[1] > 300.0 and torques[2] > 100.0
    stiff = NOMINAL.flange_pose(q)
    compliant = NOMINAL.with_compliance(np.full(6, 1e-6), np.array([25.0, 30.0, 12.0]))
    sag = compliant.flange_pose(q)[:3, 3] - stiff[:3, 3]
    assert sag[2] < -0.2 and np.linalg.norm(sag) < 3.0


def test_moves_take_the_time_of_their_slowest_axis() -> None:
    motion = MotionTime()
    home = HOME
    assert motion.move_time_s(home, home) == 0.0
    # 90 deg of A1 at 150 deg/s, 300 deg/s^2: 0.6 s cruising + 0.5 s of ramps, + settling.
    far = home + np.array([90.0, 0, 0, 0, 0, 0])
    assert motion.move_time_s(home, far) == pytest.approx(90 / 150 + 150 / 300 + 0.3)
    # A short move never reaches full speed: 2 sqrt(d / a).
    near = home + np.array([0, 0, 0, 0, 0, 6.0])
    assert motion.move_time_s(home, near) == pytest.approx(2 * np.sqrt(6.0 / 600.0) + 0.3)
    # Axes move together: the slowest sets the time.
    both = home + np.array([90.0, 0, 0, 0, 0, 6.0])
    assert motion.move_time_s(home, both) == pytest.approx(motion.move_time_s(home, far))
    arm = robot(9)
    arm.move_joints(far)
    arm.move_joints(both)
    assert arm.motion_time_s == pytest.approx(
        motion.move_time_s(home, far) + motion.move_time_s(far, both)
    )
