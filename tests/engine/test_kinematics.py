"""The engine's serial chain: the simulator's old model exactly, inverse, JSON."""

from __future__ import annotations

import numpy as np
import pytest

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray, rotation_from_rotvec, transform_from_rt
from backend.engine.kinematics import SerialChain, chain_from_config
from backend.sim.robot import KinematicModel, RobotErrors
from backend.station.config import load_station

STATION = load_station()
NOMINAL = chain_from_config(STATION.robot)
HOME = np.asarray(STATION.robot.home_deg, dtype=float)


def old_flange_pose(model: SerialChain, q_deg: FloatArray) -> FloatArray:
    """backend/sim/robot.py's KinematicModel.flange_pose before issue 9 (rigid part)."""
    q = np.radians(np.asarray(q_deg, dtype=float) + model.zero_offsets_deg)
    T = np.eye(4)
    for i in range(6):
        T = T @ model.T_parent_joint[i]
        T = T @ transform_from_rt(rotation_from_rotvec(model.axes[i] * q[i]), np.zeros(3))
    return T @ model.T_link6_flange


def random_joints(rng: np.random.Generator, n: int) -> FloatArray:
    lo, hi = NOMINAL.limits_deg[:, 0], NOMINAL.limits_deg[:, 1]
    return rng.uniform(lo, hi, size=(n, 6))


def test_forward_kinematics_is_the_old_model_exactly() -> None:
    rng = np.random.default_rng(0)
    e = RobotErrors()
    perturbed = KinematicModel.from_config(STATION.robot).with_errors(
        rng, e.link_sigma_mm, e.origin_angle_sigma_deg, e.zero_sigma_deg
    )
    Q = random_joints(rng, 50)
    for chain in (NOMINAL, perturbed):
        batch = chain.flange_poses(Q)
        for q, T in zip(Q, batch, strict=True):
            np.testing.assert_allclose(T, old_flange_pose(chain, q), rtol=0, atol=1e-10)
            np.testing.assert_allclose(chain.flange_pose(q), T, rtol=0, atol=1e-12)
    # The sim's model is the engine's chain: same poses when rigid.
    model = KinematicModel.from_config(STATION.robot)
    np.testing.assert_allclose(model.flange_poses(Q), NOMINAL.flange_poses(Q), atol=1e-12)


def test_home_pose_of_the_kr16_chain() -> None:
    T = NOMINAL.flange_pose(HOME)
    np.testing.assert_allclose(T[:3, 3], [260 + 670, 0, 675 + 680 - 35 - 158], atol=1e-9)


def test_inverse_round_trip_single_and_batch() -> None:
    rng = np.random.default_rng(3)
    Q = np.column_stack(
        [
            rng.uniform(-90, 90, 30),
            rng.uniform(-110, -40, 30),
            rng.uniform(40, 120, 30),
            rng.uniform(-90, 90, 30),
            rng.uniform(20, 100, 30),
            rng.uniform(-90, 90, 30),
        ]
    )
    T = NOMINAL.flange_poses(Q)
    for q, Ti in zip(Q[:10], T[:10], strict=True):
        q_back = NOMINAL.inverse(Ti, HOME)
        np.testing.assert_allclose(NOMINAL.flange_pose(q_back), Ti, atol=1e-8)
        np.testing.assert_allclose(q_back, q, atol=1e-6)
    np.testing.assert_allclose(NOMINAL.inverse_batch(T), Q, atol=1e-6)
    # The other wrist branch when asked for it: same pose, A5 negated.
    for q, Ti in zip(Q[:5], T[:5], strict=True):
        other = q + np.array([0, 0, 0, 180.0, 0, 180.0])
        other[4] = -q[4]
        other = (other + 180.0) % 360.0 - 180.0
        flipped = NOMINAL.inverse_batch(Ti[None], near_deg=other)[0]
        np.testing.assert_allclose(NOMINAL.flange_pose(flipped), Ti, atol=1e-8)
        np.testing.assert_allclose(flipped, other, atol=1e-6)


def test_inverse_of_a_perturbed_chain_refines_the_seeds() -> None:
    rng = np.random.default_rng(5)
    e = RobotErrors()
    perturbed = (
        KinematicModel.from_config(STATION.robot)
        .with_errors(rng, e.link_sigma_mm, e.origin_angle_sigma_deg, e.zero_sigma_deg)
        .rigid()
    )
    q = np.array([20.0, -80.0, 100.0, 30.0, 60.0, -40.0])
    T = perturbed.flange_pose(q)
    q_back = perturbed.inverse(T, HOME)
    np.testing.assert_allclose(perturbed.flange_pose(q_back), T, atol=1e-7)
    np.testing.assert_allclose(perturbed.inverse_batch(T[None])[0], q_back, atol=1e-6)


def test_unreachable_pose_and_bad_shapes_are_refused() -> None:
    far = np.eye(4)
    far[:3, 3] = [3000.0, 0.0, 500.0]
    with pytest.raises(InputError) as info:
        NOMINAL.inverse(far, HOME)
    assert info.value.field == "T_base_flange"
    with pytest.raises(InputError) as info:
        NOMINAL.inverse_batch(far)
    assert info.value.field == "T_base_flange"
    with pytest.raises(InputError) as info:
        NOMINAL.flange_poses(np.zeros((3, 5)))
    assert info.value.field == "joints_deg"
    with pytest.raises(InputError) as info:
        NOMINAL.flange_poses(np.full((2, 6), np.nan))
    assert info.value.field == "joints_deg"


def test_json_round_trip_and_bad_json() -> None:
    again = SerialChain.from_json(NOMINAL.as_json())
    q = np.array([10.0, -70.0, 80.0, 5.0, 45.0, 0.0])
    np.testing.assert_allclose(again.flange_pose(q), NOMINAL.flange_pose(q), atol=1e-12)
    data = NOMINAL.as_json()
    data["axes"] = [[0, 0, 1]] * 5
    with pytest.raises(InputError) as info:
        SerialChain.from_json(data)
    assert info.value.field == "axes"
