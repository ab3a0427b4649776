"""Workpiece frame by the 3-2-1 rule (Eq. 3-5) and by N-point best fit."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.engine.errors import InputError
from backend.engine.frames import invert, transform_points
from backend.engine.workpiece import rigid_best_fit, solve_321, solve_rps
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
