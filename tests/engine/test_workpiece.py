"""Workpiece frame by the 3-2-1 rule (Eq. 3-5) and by N-point best fit."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.engine.errors import InputError
from backend.engine.frames import invert, rotation_from_rotvec, skew, transform_points
from backend.engine.workpiece import (
    RPS_321,
    _condition_jacobian,
    _conditions,
    _selection,
    rigid_best_fit,
    solve_321,
    solve_rps,
)
from tests.utils.synthetic import random_transform, rps_points

METHODS = ["penalty", "so3"]


def mapped(result, measured):
    return {k: transform_points(result.T_work_base, np.asarray(v)) for k, v in measured.items()}


@pytest.mark.parametrize("method", METHODS)
def test_exact_points_recover_the_truth(method) -> None:
    nominal, measured, T_true = rps_points(seed=1)
    result = solve_321(nominal, measured, method)
    assert np.allclose(result.T_work_base, T_true, atol=1e-9)
    R = result.T_work_base[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    # The fixed axes are met; the free ones show where the feature was seen.
    assert np.allclose(result.residuals_mm["A"][1:], 0.0, atol=1e-9)
    assert np.allclose(result.residuals_mm["B"], 0.0, atol=1e-9)
    assert np.isclose(result.residuals_mm["C"][2], 0.0, atol=1e-9)
    assert np.allclose(result.residuals_mm["C"][:2], [2.0, -1.5], atol=1e-9)
    assert result.warnings == () and result.method == method


@given(seed=st.integers(0, 2**32 - 1), noise=st.sampled_from([0.0, 0.05, 0.5]))
@settings(max_examples=30, deadline=None)
def test_penalty_and_so3_agree_to_a_micrometre_thousandth(seed: int, noise: float) -> None:
    nominal, measured, _ = rps_points(seed, noise)
    a = mapped(solve_321(nominal, measured, "penalty"), measured)
    b = mapped(solve_321(nominal, measured, "so3"), measured)
    for name in "ABC":
        assert np.allclose(a[name], b[name], atol=1e-6)


def test_noisy_points_stay_within_bounds() -> None:
    # 0.05 mm per coordinate on points ~1.3 m apart: the frame is good to ~0.2 mm at the
    # points (six conditions fix six unknowns, so all the noise goes into the frame).
    for seed in range(10):
        nominal, measured, T_true = rps_points(seed, 0.05)
        result = solve_321(nominal, measured)
        for name, p in measured.items():
            truth = transform_points(T_true, np.asarray(p))
            got = transform_points(result.T_work_base, np.asarray(p))
            assert np.linalg.norm(got - truth) < 0.5, name
        for name in "ABC":
            fixed = {"A": [1, 2], "B": [0, 1, 2], "C": [2]}[name]
            assert np.allclose(result.residuals_mm[name][fixed], 0.0, atol=1e-6)


def test_rigid_best_fit_of_exact_points() -> None:
    rng = np.random.default_rng(0)
    T = random_transform(rng)
    p_base = rng.uniform(-500, 500, (6, 3))
    assert np.allclose(rigid_best_fit(p_base, transform_points(T, p_base)), T, atol=1e-9)


@pytest.mark.parametrize("method", METHODS)
def test_best_fit_over_more_points_with_chosen_axes(method) -> None:
    rng = np.random.default_rng(7)
    T_work_base = invert(random_transform(rng))
    nominal = {f"R{k}": rng.uniform(-800, 800, 3) for k in range(6)}
    measured = {k: transform_points(invert(T_work_base), v) for k, v in nominal.items()}
    axes = {"R0": "xyz", "R1": "yz", "R2": "z", "R3": "z", "R4": "xy", "R5": "x"}
    result = solve_rps(nominal, measured, axes, method)
    assert np.allclose(result.T_work_base, T_work_base, atol=1e-8)
    # With noise and redundancy, the chosen axes are met in the least-squares sense.
    noisy = {k: v + rng.normal(0, 0.05, 3) for k, v in measured.items()}
    result = solve_rps(nominal, noisy, axes, method)
    assert np.abs(result.T_work_base[:3, 3] - T_work_base[:3, 3]).max() < 1.0
    used = np.array([result.residuals_mm[k]["xyz".index(a)] for k, ax in axes.items() for a in ax])
    assert np.sqrt(np.mean(used**2)) < 0.1


def test_missing_and_bad_points_name_their_field() -> None:
    nominal, measured, _ = rps_points(seed=2)
    with pytest.raises(InputError, match="missing") as info:
        solve_321({k: v for k, v in nominal.items() if k != "C"}, measured)
    assert info.value.field == "nominal_work_mm.C"
    with pytest.raises(InputError, match=r"\[x, y, z\]") as info:
        solve_321(nominal, {**measured, "B": [1.0, 2.0]})
    assert info.value.field == "measured_base_mm.B"
    with pytest.raises(InputError, match="A, B and C only") as info:
        solve_321({**nominal, "D": [0, 0, 0]}, measured)
    assert info.value.field == "nominal_work_mm.D"
    with pytest.raises(InputError, match="unknown method") as info:
        solve_321(nominal, measured, "magic")
    assert info.value.field == "method"


def test_collinear_points_are_refused() -> None:
    line = {"A": [0.0, 0.0, 0.0], "B": [100.0, 0.0, 0.0], "C": [250.0, 0.0, 0.0]}
    nominal, _, _ = rps_points(seed=3)
    with pytest.raises(InputError, match="collinear") as info:
        solve_321(nominal, line)
    assert info.value.field == "measured_base_mm"


def test_axes_that_leave_a_freedom_are_refused() -> None:
    nominal, measured, _ = rps_points(seed=4)
    with pytest.raises(InputError, match="do not fix all six") as info:
        solve_rps(nominal, measured, {"A": "z", "B": "xyz", "C": "z"})
    assert info.value.field == "axes"
    with pytest.raises(InputError, match="subset of 'xyz'") as info:
        solve_rps(nominal, measured, {"A": "yw", "B": "xyz", "C": "z"})
    assert info.value.field == "axes.A"
    with pytest.raises(InputError, match="at least 3 reference points"):
        solve_rps(nominal, measured, {"A": "xyz", "B": "xyz"})


def test_a_wrong_feature_is_warned() -> None:
    nominal, measured, _ = rps_points(seed=5)
    shifted = {**nominal, "C": nominal["C"] + np.array([40.0, 0.0, 0.0])}
    result = solve_321(shifted, measured)
    assert any(
        w.startswith("point C is 38") or w.startswith("point C is 4") for w in result.warnings
    )


def test_so3_newton_ends_at_the_rounding_floor() -> None:
    # One more Newton step from the answer moves it by rounding only: the stopping rule
    # does not leave a correction behind. And the six conditions of Eq. 3 are met. The
    # slot and the plane point are seen 30 and 72 mm along their free axes, so the Kabsch
    # start is further off (two Newton steps would leave 3e-8 mm).
    names = list(RPS_321)
    sel = _selection(names, RPS_321)
    for seed in range(40):
        nominal, measured, _ = rps_points(seed, 0.5)
        nominal["A"] = nominal["A"] + [30.0, 0.0, 0.0]
        nominal["C"] = nominal["C"] + [60.0, -40.0, 0.0]
        T = solve_321(nominal, measured, "so3").T_work_base
        p_base = np.array([measured[n] for n in names])
        p_work = np.array([nominal[n] for n in names])
        R, t = T[:3, :3], T[:3, 3]
        F = _conditions(R, t, p_base, p_work, sel)
        assert np.abs(F).max() < 1e-9
        step = np.linalg.solve(_condition_jacobian(p_base @ R.T, sel), -F)
        assert np.abs(step[:3]).max() < 1e-14, seed  # rad
        assert np.abs(step[3:]).max() < 1e-11, seed  # mm


def test_condition_jacobian_is_the_derivative_on_so3() -> None:
    # Rows [-[y_k]x[a], e_a] with y_k = R p_k, and central differences of Eq. 3 under
    # R <- Exp(h e_j) R, t <- t + h e_j.
    rng = np.random.default_rng(3)
    names = ["P0", "P1", "P2", "P3"]
    axes = {"P0": "xyz", "P1": "zy", "P2": "x", "P3": "yz"}
    sel = _selection(names, axes)
    p_base, p_work = rng.uniform(-800, 800, (4, 3)), rng.uniform(-800, 800, (4, 3))
    T = random_transform(rng)
    R, t = T[:3, :3], T[:3, 3]
    J = _condition_jacobian(p_base @ R.T, sel)
    pairs = [(k, "xyz".index(a)) for k, name in enumerate(names) for a in axes[name]]
    expected = [np.concatenate([-skew(R @ p_base[k])[a], np.eye(3)[a]]) for k, a in pairs]
    assert np.allclose(J, np.array(expected), rtol=0.0, atol=1e-12)
    h = 1e-6
    for j in range(3):
        e = np.eye(3)[j]
        plus = _conditions(rotation_from_rotvec(h * e) @ R, t, p_base, p_work, sel)
        minus = _conditions(rotation_from_rotvec(-h * e) @ R, t, p_base, p_work, sel)
        assert np.allclose((plus - minus) / (2 * h), J[:, j], atol=1e-5)
        plus = _conditions(R, t + h * e, p_base, p_work, sel)
        minus = _conditions(R, t - h * e, p_base, p_work, sel)
        assert np.allclose((plus - minus) / (2 * h), J[:, 3 + j], atol=1e-5)


@pytest.mark.parametrize("name", ["A", "B", "C"])
@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (None, "three finite numbers"),
        ("abc", r"\[x, y, z\]"),
        ([1.0, 2.0], "three finite numbers"),
        ([[1.0, 2.0, 3.0]], "three finite numbers"),
        ([1.0, [2.0], 3.0], r"\[x, y, z\]"),
        ([1.0, 2.0, float("nan")], "three finite numbers"),
    ],
)
def test_a_bad_point_anywhere_names_its_field(name, bad, message) -> None:
    nominal, measured, _ = rps_points(seed=2)
    with pytest.raises(InputError, match=message) as info:
        solve_321(nominal, {**measured, name: bad}, "so3")
    assert info.value.field == f"measured_base_mm.{name}"
    # Two bad points: the first in the order A, B, C is named.
    with pytest.raises(InputError) as info:
        solve_321({**nominal, name: bad, "C": [1.0, 2.0]}, measured, "so3")
    assert info.value.field == f"nominal_work_mm.{name}"


def test_points_as_lists_tuples_and_arrays_give_one_frame() -> None:
    nominal, measured, _ = rps_points(seed=6, noise_mm=0.05)
    expected = solve_321(nominal, measured, "so3").T_work_base
    mixed = {"A": list(measured["A"]), "B": tuple(measured["B"]), "C": measured["C"]}
    assert np.array_equal(solve_321(nominal, mixed, "so3").T_work_base, expected)


def test_axes_as_lists_and_bad_axes_every_time() -> None:
    nominal, measured, _ = rps_points(seed=4, noise_mm=0.05)
    listed = {"A": ["y", "z"], "B": ["x", "y", "z"], "C": ["z"]}
    assert np.array_equal(
        solve_rps(nominal, measured, listed).T_work_base,
        solve_rps(nominal, measured, RPS_321).T_work_base,
    )
    for _ in range(2):  # a refused selection is refused again, not remembered
        with pytest.raises(InputError, match="subset of 'xyz'") as info:
            solve_rps(nominal, measured, {"A": "yy", "B": "xyz", "C": "z"})
        assert info.value.field == "axes.A"


@pytest.mark.parametrize("method", METHODS)
def test_six_conditions_that_leave_a_freedom_are_refused(method) -> None:
    # Six conditions, none along z: the Jacobian has rank 5 (z translation free).
    nominal, measured, _ = rps_points(seed=4)
    with pytest.raises(InputError, match=r"\(6 conditions\) do not fix all six") as info:
        solve_rps(nominal, measured, {"A": "xy", "B": "xy", "C": "xy"}, method)
    assert info.value.field == "axes"


def test_points_no_frame_can_meet_are_refused() -> None:
    # A fixes y, z: it must lie on the line y = 50, z = 0, which passes 50 mm from B (fixed
    # in full); measured, A is 30 mm from B, so no rigid motion meets the six conditions.
    nominal = {"A": (0.0, 50.0, 0.0), "B": (100.0, 0.0, 0.0), "C": (50.0, 100.0, 0.0)}
    measured = {"A": (0.0, 0.0, 0.0), "B": (30.0, 0.0, 0.0), "C": (0.0, 40.0, 0.0)}
    with pytest.raises(InputError, match="no workpiece frame meets") as caught:
        solve_321(nominal, measured, method="so3")
    assert caught.value.field == "measured_base_mm"
    assert "misses by" in caught.value.message
    # The penalty form (Eq. 5) trades orthonormality for the conditions: it ends at a
    # reflection here, refused as such.
    with pytest.raises(InputError, match="reflection"):
        solve_321(nominal, measured, method="penalty")
