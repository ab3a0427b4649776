"""The robot makers' pose forms (``frames``): KUKA ``xyzabc``, FANUC ``xyzwpr``, ABB
``xyzq``, checked against SciPy's ``Rotation`` on random poses and the gimbal-lock
neighbourhood, and every malformed pose refused naming its field."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from backend.engine.contract import solve
from backend.engine.errors import InputError
from backend.engine.frames import (
    QUATERNION_NORM_TOLERANCE,
    as_nested_list,
    parse_pose,
    rotation_between_deg,
    rotation_from_wpr,
    rotation_from_wxyz,
    transform_from_xyzabc,
    transform_from_xyzq,
    transform_from_xyzwpr,
    wpr_from_rotation,
    xyzabc_from_transform,
    xyzq_from_transform,
    xyzwpr_from_transform,
)
from tests.utils.bodies import flexible_body, stationary_body

#: Pitches at and around the gimbal lock (|p| = 90 deg), degrees.
NEAR_LOCK_DEG = [
    s * (90.0 - e) for s in (1.0, -1.0) for e in (0.0, 1e-9, 1e-7, 1e-5, 1e-3, 0.1, -1e-7)
]


def _random_poses(seed: int, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` random positions (mm) and W/P/R (deg): 2/3 uniform, 1/3 near the lock."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        w, r = rng.uniform(-180.0, 180.0, 2)
        p = rng.uniform(-90.0, 90.0) if k % 3 else NEAR_LOCK_DEG[k % len(NEAR_LOCK_DEG)]
        out.append((rng.uniform(-3000.0, 3000.0, 3), np.array([w, p, r])))
    return out


def _angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0


def test_fanuc_wpr_is_fixed_axis_xyz_as_scipy_and_kuka_reversed() -> None:
    for xyz, wpr in _random_poses(1, 600):
        R_scipy = Rotation.from_euler("xyz", wpr, degrees=True).as_matrix()  # extrinsic
        T = transform_from_xyzwpr([*xyz, *wpr])
        assert np.abs(T[:3, :3] - R_scipy).max() < 1e-14
        assert np.array_equal(T[:3, 3], xyz)
        # The same matrix as KUKA's with the angles listed the other way round.
        w, p, r = wpr
        assert np.abs(transform_from_xyzabc([*xyz, r, p, w]) - T).max() == 0.0


def test_fanuc_round_trip_keeps_the_pose_and_the_angles_away_from_the_lock() -> None:
    for xyz, wpr in _random_poses(2, 600):
        T = transform_from_xyzwpr([*xyz, *wpr])
        back = xyzwpr_from_transform(T)
        assert np.abs(transform_from_xyzwpr(back) - T).max() < 1e-12
        assert np.array_equal(back[:3], xyz)
        assert -90.0 <= back[4] <= 90.0
        if abs(wpr[1]) < 89.0:
            assert np.abs(_angle_diff(back[3:], wpr)).max() < 1e-9
        # SciPy reads the angles back to the same rotation.
        R = Rotation.from_euler("xyz", back[3:], degrees=True).as_matrix()
        assert np.abs(R - T[:3, :3]).max() < 1e-12


@pytest.mark.parametrize("p", [90.0, -90.0])
def test_fanuc_at_the_gimbal_lock_reports_w_zero_and_keeps_the_rotation(p: float) -> None:
    for w, r in ((0.0, 0.0), (30.0, 10.0), (-120.0, 45.0), (170.0, -170.0)):
        R = rotation_from_wpr(w, p, r)
        wpr = wpr_from_rotation(R)
        assert wpr[0] == 0.0
        assert wpr[1] == p
        assert np.abs(rotation_from_wpr(*wpr) - R).max() < 1e-12
        # Only r - w (p = +90) or r + w (p = -90) is defined.
        assert abs(_angle_diff(wpr[2], r - w if p > 0 else r + w)) < 1e-9


def test_abb_quaternion_is_scalar_first_as_scipy() -> None:
    rng = np.random.default_rng(3)
    quats = list(Rotation.random(500, random_state=4).as_quat(scalar_first=True))
    # Near the lock of the Euler forms, and the half turns (q1 = 0).
    quats += [
        Rotation.from_euler(
            "xyz", [rng.uniform(-180, 180), p, rng.uniform(-180, 180)], True
        ).as_quat(scalar_first=True)
        for p in NEAR_LOCK_DEG
    ]
    quats += [np.array([0.0, 1.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]), np.eye(4)[0]]
    for q in quats:
        xyz = rng.uniform(-3000.0, 3000.0, 3)
        R_scipy = Rotation.from_quat(q, scalar_first=True).as_matrix()
        for sign in (1.0, -1.0):  # q and -q: one rotation
            T = transform_from_xyzq([*xyz, *(sign * q)])
            assert np.abs(T[:3, :3] - R_scipy).max() < 1e-14
            assert np.array_equal(T[:3, 3], xyz)
        back = xyzq_from_transform(T)
        assert back[3] >= 0.0
        assert np.isclose(np.linalg.norm(back[3:]), 1.0, atol=1e-15)
        assert np.abs(transform_from_xyzq(back) - T).max() < 1e-12
        # The quaternion comes back itself, up to its sign.
        assert min(np.abs(back[3:] - q).max(), np.abs(back[3:] + q).max()) < 1e-12


def test_the_three_forms_and_the_matrix_read_one_pose_alike() -> None:
    for xyz, wpr in _random_poses(5, 300):
        T = transform_from_xyzwpr([*xyz, *wpr])
        forms = [
            as_nested_list(T),
            {"xyzabc": list(xyzabc_from_transform(T))},
            {"xyzwpr": list(xyzwpr_from_transform(T))},
            {"xyzq": list(xyzq_from_transform(T))},
        ]
        for form in forms:
            assert np.abs(parse_pose(form, "p") - T).max() < 1e-12


def test_a_rounded_quaternion_is_normalised_and_one_far_off_is_refused() -> None:
    q = Rotation.from_euler("xyz", [10.0, 20.0, 30.0], degrees=True).as_quat(scalar_first=True)
    rounded = np.round(q, 4)
    R = rotation_from_wxyz(rounded)
    assert np.abs(R.T @ R - np.eye(3)).max() < 1e-15
    assert np.isclose(np.linalg.det(R), 1.0)
    assert rotation_between_deg(R, rotation_from_wpr(10.0, 20.0, 30.0)) < 0.01
    inside = q * (1.0 + 0.9 * QUATERNION_NORM_TOLERANCE)
    assert np.abs(rotation_from_wxyz(inside) - rotation_from_wxyz(q)).max() < 1e-15
    for scale in (1.0 + 1.1 * QUATERNION_NORM_TOLERANCE, 1.0 - 1.1 * QUATERNION_NORM_TOLERANCE):
        with pytest.raises(InputError, match="unit length") as info:
            parse_pose({"xyzq": [0.0, 0.0, 0.0, *(q * scale)]}, "T_base_flange")
        assert info.value.field == "T_base_flange.xyzq"


@pytest.mark.parametrize(
    ("value", "field", "message"),
    [
        ({"xyzwpr": [1, 2, 3, 4, 5]}, "p.xyzwpr", "expected shape"),
        ({"xyzwpr": [1, 2, 3, 4, 5, 6, 7]}, "p.xyzwpr", "expected shape"),
        ({"xyzwpr": [1, 2, 3, 4, 5, "w"]}, "p.xyzwpr", "expected numbers"),
        ({"xyzwpr": [1, 2, 3, 4, 5, None]}, "p.xyzwpr", "NaN"),
        ({"xyzwpr": [1, 2, 3, 4, float("inf"), 6]}, "p.xyzwpr", "NaN or infinite"),
        ({"xyzwpr": "1 2 3 4 5 6"}, "p.xyzwpr", "expected"),
        ({"xyzq": [1, 2, 3, 1, 0, 0]}, "p.xyzq", "expected shape"),
        ({"xyzq": [1, 2, 3, 1, 0, 0, 0, 0]}, "p.xyzq", "expected shape"),
        ({"xyzq": [1, 2, 3, 1, 0, 0, "zero"]}, "p.xyzq", "expected numbers"),
        ({"xyzq": [1, 2, 3, 0, 0, 0, 0]}, "p.xyzq", r"\|q\| = 0 "),
        ({"xyzq": [1, 2, 3, 2, 0, 0, 0]}, "p.xyzq", r"\|q\| = 2 "),
        ({"xyzq": [1, 2, 3, 0.99, 0, 0, 0]}, "p.xyzq", "unit length"),
        ({"xyzq": [1, 2, 3, 1, 0, 0, float("nan")]}, "p.xyzq", "NaN"),
        ({"xyzabc": [0] * 6, "xyzwpr": [0] * 6}, "p", "one form, not xyzabc and xyzwpr"),
        ({"xyzq": [0, 0, 0, 1, 0, 0, 0], "xyzwpr": [0] * 6}, "p", "one form"),
        ({"xyzwpr": [0] * 6, "extra": 1}, "p", "4x4 list or one of"),
        ({}, "p", "4x4 list or one of"),
        ({"wpr": [0] * 6}, "p", "4x4 list or one of"),
    ],
)
def test_bad_poses_are_refused_naming_the_field(value, field, message) -> None:
    with pytest.raises(InputError, match=message) as info:
        parse_pose(value, "p")
    assert info.value.field == field


# --- through the solver contract ------------------------------------------------------


def _in_form(T: Any, form: str) -> Any:
    T = np.asarray(T, dtype=float)
    convert = {
        "xyzabc": xyzabc_from_transform,
        "xyzwpr": xyzwpr_from_transform,
        "xyzq": xyzq_from_transform,
    }
    return as_nested_list(T) if form == "4x4" else {form: [float(v) for v in convert[form](T)]}


FORMS = ("xyzwpr", "xyzq", "xyzabc", "4x4")


def test_the_contract_solves_flexible_scans_in_every_form() -> None:
    body, data = flexible_body(seed=1)
    for k, scan in enumerate(body["scans"]):
        scan["T_base_flange"] = _in_form(parse_pose(scan["T_base_flange"], "p"), FORMS[k % 4])
    result = solve("flexible", body)
    assert np.allclose(result["T_flange_sensor"], data.T_flange_sensor, atol=1e-6)
    assert np.allclose(result["sphere_centre_base_mm"], data.sphere_centre_base_mm, atol=1e-6)


@pytest.mark.parametrize("form", ["xyzwpr", "xyzq"])
def test_the_contract_solves_stationary_with_fanuc_and_abb_poses(form: str) -> None:
    body, data = stationary_body(seed=1)
    want = solve("stationary", copy.deepcopy(body))
    for key in ("T_base_flange", "T_flange_flex"):
        body[key] = _in_form(parse_pose(body[key], key), form)
    target = body["target"]
    target["T_front_back"] = _in_form(parse_pose(target["T_front_back"], "t"), form)
    got = solve("stationary", body)
    assert np.abs(np.array(got["T_base_sensor"]) - np.array(want["T_base_sensor"])).max() < 1e-9
    assert np.allclose(got["T_base_sensor"], data.T_base_sensor, atol=1e-6)


@pytest.mark.parametrize(
    ("pose", "field", "message"),
    [
        ({"xyzq": [0, 0, 0, 1, 1, 0, 0]}, "scans[3].T_base_flange.xyzq", "unit length"),
        ({"xyzwpr": [0, 0, 0]}, "scans[3].T_base_flange.xyzwpr", "expected shape"),
        ({"xyzwpr": [0] * 6, "xyzq": [0] * 7}, "scans[3].T_base_flange", "one form"),
    ],
)
def test_the_contract_refuses_bad_poses_naming_the_scan(
    pose: Any, field: str, message: str
) -> None:
    body, _ = flexible_body(seed=1)
    body["scans"][3]["T_base_flange"] = pose
    with pytest.raises(InputError, match=message) as info:
        solve("flexible", body)
    assert info.value.field == field
