"""Frame helpers: KUKA A/B/C, transforms, orthonormalisation, pose parsing (contract)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from backend.engine.errors import InputError
from backend.engine.frames import (
    abc_from_rotation,
    as_nested_list,
    exp_so3,
    invert,
    orthonormalize,
    parse_pose,
    parse_vector,
    rot_x,
    rot_y,
    rot_z,
    rotation_angle_deg,
    rotation_from_abc,
    rotation_from_rotvec,
    rotvec_from_rotation,
    transform_from_rt,
    transform_from_xyzabc,
    transform_points,
    wxyz_from_rotation,
    xyzabc_from_transform,
)
from tests.utils.synthetic import random_rotation

angles = st.floats(-179.999, 180.0, allow_nan=False)
inner = st.floats(-89.9, 89.9, allow_nan=False)
coords = st.floats(-5000.0, 5000.0, allow_nan=False)


def test_kuka_convention_is_rz_ry_rx() -> None:
    R = rotation_from_abc(30.0, 20.0, 10.0)
    assert np.allclose(R, rot_z(30.0) @ rot_y(20.0) @ rot_x(10.0))
    assert np.allclose(rot_z(90.0) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    assert np.allclose(rot_x(90.0) @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    assert np.allclose(rot_y(90.0) @ [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])


@given(a=angles, b=inner, c=angles)
@settings(max_examples=200, deadline=None)
def test_abc_round_trip(a: float, b: float, c: float) -> None:
    abc = abc_from_rotation(rotation_from_abc(a, b, c))
    assert np.allclose(rotation_from_abc(*abc), rotation_from_abc(a, b, c), atol=1e-12)
    # Away from the lock the angles themselves come back (a, c modulo 360).
    assert np.isclose(abc[1], b, atol=1e-7)
    for got, want in ((abc[0], a), (abc[2], c)):
        assert np.isclose((got - want + 180.0) % 360.0 - 180.0, 0.0, atol=1e-7)


@pytest.mark.parametrize("b", [90.0, -90.0])
@pytest.mark.parametrize(("a", "c"), [(0.0, 0.0), (30.0, 10.0), (-120.0, 45.0), (170.0, -170.0)])
def test_abc_at_gimbal_lock_keeps_the_rotation_and_reports_c_zero(a, b, c) -> None:
    R = rotation_from_abc(a, b, c)
    abc = abc_from_rotation(R)
    assert abc[2] == 0.0
    assert np.isclose(abc[1], b)
    assert np.allclose(rotation_from_abc(*abc), R, atol=1e-12)
    # Only a - c (b = +90) or a + c (b = -90) is defined.
    expected = a - c if b > 0 else a + c
    assert np.isclose((abc[0] - expected + 180.0) % 360.0 - 180.0, 0.0, atol=1e-9)


@given(x=coords, y=coords, z=coords, a=angles, b=inner, c=angles)
@settings(max_examples=100, deadline=None)
def test_xyzabc_round_trip(x, y, z, a, b, c) -> None:
    T = transform_from_xyzabc([x, y, z, a, b, c])
    assert np.allclose(transform_from_xyzabc(xyzabc_from_transform(T)), T, atol=1e-9)


@given(seed=st.integers(0, 2**32 - 1))
@settings(max_examples=100, deadline=None)
def test_transforms_invert_and_chain(seed: int) -> None:
    rng = np.random.default_rng(seed)
    T_a_b = transform_from_rt(random_rotation(rng), rng.uniform(-1000, 1000, 3))
    T_b_c = transform_from_rt(random_rotation(rng), rng.uniform(-1000, 1000, 3))
    p_c = rng.uniform(-100, 100, (5, 3))
    assert np.allclose(invert(T_a_b) @ T_a_b, np.eye(4), atol=1e-12)
    assert np.allclose(
        transform_points(T_a_b @ T_b_c, p_c),
        transform_points(T_a_b, transform_points(T_b_c, p_c)),
        atol=1e-9,
    )


@given(seed=st.integers(0, 2**32 - 1), angle=st.floats(0.0, 179.0))
@settings(max_examples=100, deadline=None)
def test_rotvec_round_trip(seed: int, angle: float) -> None:
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    rotvec = axis / np.linalg.norm(axis) * np.radians(angle)
    R = rotation_from_rotvec(rotvec)
    assert np.allclose(rotvec_from_rotation(R), rotvec, atol=1e-9)
    assert np.isclose(rotation_angle_deg(R), angle, atol=1e-6)


@pytest.mark.parametrize("angle_deg", [179.99, 179.999, 179.9999])
def test_rotvec_near_180_degrees(angle_deg: float) -> None:
    rotvec = np.array([0.0, 0.6, 0.8]) * np.radians(angle_deg)
    R = rotation_from_rotvec(rotvec)
    assert np.allclose(rotation_from_rotvec(rotvec_from_rotation(R)), R, atol=1e-9)


def test_rotvec_at_180_degrees() -> None:
    rotvec = np.array([0.0, 0.6, 0.8]) * np.pi
    R = rotation_from_rotvec(rotvec)
    assert np.allclose(rotation_from_rotvec(rotvec_from_rotation(R)), R, atol=1e-9)


@pytest.mark.parametrize(
    "angle_rad",
    [0.0, 1e-300, 1e-20, 1e-16, 1e-15, 1e-12, 1e-8, 1e-4, 0.3, 2.0, np.pi - 1e-6, np.pi],
)
def test_exp_so3_matches_scipy_from_tiny_to_half_turn(angle_rad: float) -> None:
    rng = np.random.default_rng(int(1e3 * angle_rad) + 1)
    for _ in range(20):
        axis = rng.normal(size=3)
        omega = axis / np.linalg.norm(axis) * angle_rad
        R = exp_so3(omega)
        expected = Rotation.from_rotvec(omega).as_matrix()
        np.testing.assert_allclose(R, expected, rtol=0.0, atol=1e-15)
        # Relative accuracy where 1 - cos(th) would cancel: the antisymmetric part is
        # sin(th)/th [omega]x, the symmetric off-diagonal part (1 - cos(th))/th^2 w_i w_j.
        if angle_rad > 0.0:
            sym = 0.5 * (R + R.T) - np.diag(np.diag(R))
            expected_sym = 0.5 * (expected + expected.T) - np.diag(np.diag(expected))
            np.testing.assert_allclose(sym, expected_sym, rtol=1e-12, atol=1e-300)
            np.testing.assert_allclose(0.5 * (R - R.T), 0.5 * (expected - expected.T), rtol=1e-14)
    assert np.array_equal(rotation_from_rotvec(omega), R)
    assert np.array_equal(exp_so3(list(omega)), R)


def test_quaternion_is_scalar_first_and_positive() -> None:
    q = wxyz_from_rotation(rot_z(90.0))
    assert np.allclose(q, [np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)])
    assert wxyz_from_rotation(rot_x(270.0))[0] >= 0


def test_orthonormalize_projects_and_never_reflects() -> None:
    rng = np.random.default_rng(0)
    R = random_rotation(rng)
    noisy = R + rng.normal(0, 1e-3, (3, 3))
    P = orthonormalize(noisy)
    assert np.allclose(P.T @ P, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(P), 1.0)
    assert np.abs(P - R).max() < 3e-3
    assert np.isclose(np.linalg.det(orthonormalize(np.diag([1.0, 1.0, -1.0]))), 1.0)


def test_parse_pose_accepts_both_forms() -> None:
    T = transform_from_xyzabc([100.0, -20.0, 300.0, 10.0, 20.0, 30.0])
    assert np.allclose(parse_pose(as_nested_list(T), "p"), T)
    assert np.allclose(parse_pose({"xyzabc": [100, -20, 300, 10, 20, 30]}, "p"), T)


def test_parse_pose_projects_the_papers_rounded_matrix() -> None:
    paper = [
        [0.647394, 0.01769, 0.76195, -46.037782],
        [-0.014428, 0.999836, -0.010954, -4.455687],
        [-0.762019, -0.003901, 0.647543, 413.045474],
        [0, 0, 0, 1],
    ]
    T = parse_pose(paper, "T_flange_sensor")
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    assert np.abs(T - np.array(paper)).max() < 1e-3


@pytest.mark.parametrize(
    ("value", "field", "message"),
    [
        ({"xyzabc": [1, 2, 3]}, "p.xyzabc", "expected shape"),
        ({"xyzabc": [1, 2, 3, 4, 5, "a"]}, "p.xyzabc", "expected numbers"),
        ({"xyz": [1, 2, 3, 4, 5, 6]}, "p", "4x4 list or"),
        ([[1, 0, 0], [0, 1, 0], [0, 0, 1]], "p", "expected shape"),
        ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]], "p", "last row"),
        ([[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "p", "not a rotation"),
        ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]], "p", "not a rotation"),
        ([[1, 0, 0, float("nan")], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "p", "NaN"),
        # numpy reads a JSON null as NaN.
        ([[1, 0, 0, None], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "p", "NaN"),
        ("pose", "p", "expected numbers"),
    ],
)
def test_parse_pose_errors_name_the_field(value, field, message) -> None:
    with pytest.raises(InputError, match=message) as info:
        parse_pose(value, "p")
    assert info.value.field == field


def test_parse_vector() -> None:
    assert np.allclose(parse_vector([1, 2, 3], "v"), [1, 2, 3])
    with pytest.raises(InputError, match="expected shape") as info:
        parse_vector([1, 2], "scans[0].centre_mm")
    assert info.value.field == "scans[0].centre_mm"
