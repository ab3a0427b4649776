"""The change-point test (two-sided tabular CUSUM) on seeded synthetic deviations."""

from __future__ import annotations

import numpy as np
import pytest

from backend.engine.change_point import (
    CHANGED,
    DEFAULT_PARAMS,
    IN_CONTROL,
    NOT_ENOUGH,
    CusumParams,
    arl_siegmund,
    decision_interval,
    sensor_cusum,
)
from backend.engine.errors import InputError

SIGMA_MM = 0.3
M, L = DEFAULT_PARAMS.reference_products, DEFAULT_PARAMS.lag_products


def deviations(seed: int, n: int, points: int = 1, sigma: float = SIGMA_MM) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, sigma, (n, points, 3))


def recursion(z: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
    """Page's recursion, one product at a time (Montgomery eq. 9.2-9.3)."""
    up, down = np.zeros_like(z), np.zeros_like(z)
    cu, cd = np.zeros(z.shape[1]), np.zeros(z.shape[1])
    for t, row in enumerate(z):
        cu, cd = np.maximum(0.0, cu + row - k), np.maximum(0.0, cd - row - k)
        up[t], down[t] = cu, cd
    return up, down


def test_sums_are_pages_recursion_on_the_standardised_statistic() -> None:
    d = deviations(1, 900, points=3)
    d[:, :, 1] += np.linspace(0.0, 0.2, 900)[:, None]  # a slow drift
    result = sensor_cusum(d)
    assert result.status == IN_CONTROL
    # the statistic by hand: points weighed by their reference moving-range sigma
    scale = np.mean(np.abs(np.diff(d[:M], axis=0)), axis=0) / 1.128
    y = np.mean(d / scale, axis=1)
    z = np.empty((900 - M, 3))
    for t in range(M, 900):
        end = max(M, t - L)
        window = y[end - M : end]
        sigma = np.mean(np.abs(np.diff(window, axis=0)), axis=0) / 1.128
        z[t - M] = (y[t] - window.mean(axis=0)) / sigma
    up, down = recursion(z, DEFAULT_PARAMS.k)
    np.testing.assert_allclose(result.upper[M:], up, atol=1e-9)
    np.testing.assert_allclose(result.lower[M:], down, atol=1e-9)
    assert np.all(np.isnan(result.upper[:M])) and np.all(np.isnan(result.lower[:M]))


@pytest.mark.parametrize(
    ("seed", "axis", "shift_mm"), [(2, 0, 0.6), (3, 1, -0.9), (4, 2, 0.45), (5, 1, 0.3)]
)
def test_a_step_is_named_with_its_axis_start_and_size(
    seed: int, axis: int, shift_mm: float
) -> None:
    P = 1500
    d = deviations(seed, 3000)
    d[P:, 0, axis] += shift_mm
    result = sensor_cusum(d)
    assert result.status == CHANGED
    assert result.axis == axis
    assert result.change_index is not None and result.alarm_index is not None
    # a step of 1-3 sigmas: seen within a few dozen products, its start to a few
    assert P <= result.alarm_index <= P + 60
    assert abs(result.change_index - P) <= 10
    assert result.shift_mm is not None
    assert result.shift_mm[axis] == pytest.approx(shift_mm, abs=0.5 * abs(shift_mm))
    # past the alarm the reference is frozen: the crossing sum keeps growing
    crossing = result.upper if shift_mm > 0 else result.lower
    assert crossing[-1, axis] > crossing[result.alarm_index, axis] + 100


def test_a_step_before_the_window_slides_is_still_a_step() -> None:
    d = deviations(6, 600)
    d[M + 20 :, 0, 0] += 0.9
    result = sensor_cusum(d)
    assert result.status == CHANGED and result.axis == 0
    assert result.change_index is not None and abs(result.change_index - (M + 20)) <= 5


@pytest.mark.parametrize("seed", range(10, 20))
def test_part_to_part_variation_and_a_months_drift_raise_no_alarm(seed: int) -> None:
    # 3,000 products (a month of 100 a day), three points of different spread, each
    # drifting by its own sigma over the month (the simulated cell's worst axis: 1.3)
    spread = np.array([1.0, 0.5, 1.5])[None, :, None]
    ramp = np.linspace(0.0, 1.0, 3000)[:, None, None] * np.array([1.0, -1.0, 0.5])
    d = deviations(seed, 3000, points=3) * spread + SIGMA_MM * spread * ramp
    result = sensor_cusum(d)
    assert result.status == IN_CONTROL
    assert max(np.nanmax(result.upper), np.nanmax(result.lower)) < DEFAULT_PARAMS.h


def test_a_fixed_reference_would_call_the_same_drift_a_change() -> None:
    # why the reference moves: with it frozen at the first M products (a lag as long as
    # the month), the same drift crosses h
    d = deviations(10, 3000) + np.linspace(0.0, 2 * SIGMA_MM, 3000)[:, None, None]
    fixed = CusumParams(DEFAULT_PARAMS.k, DEFAULT_PARAMS.h, M, 3000, DEFAULT_PARAMS.arl0)
    assert sensor_cusum(d, fixed).status == CHANGED
    assert sensor_cusum(d).status == IN_CONTROL


def test_too_few_products_are_not_tested() -> None:
    result = sensor_cusum(deviations(7, M))
    assert result.status == NOT_ENOUGH
    assert result.upper.shape == (M, 3) and np.all(np.isnan(result.upper))
    assert result.alarm_index is None and result.shift_mm is None
    assert sensor_cusum(deviations(7, M + 1)).status == IN_CONTROL


def test_a_noise_free_axis_does_not_divide_by_zero() -> None:
    d = deviations(8, 500)
    d[:, :, 2] = 0.25
    result = sensor_cusum(d)
    assert result.status == IN_CONTROL and np.all(np.isfinite(result.upper[M:]))
    d[400:, :, 2] += 0.01
    moved = sensor_cusum(d)
    assert moved.status == CHANGED and moved.axis == 2 and moved.change_index == 400


def test_siegmund_and_the_decision_interval() -> None:
    k = 0.5
    # Montgomery's table 9.3 pair h = 5, k = 1/2: one-sided ARL0 ~ 938 (two-sided 465)
    assert arl_siegmund(0.0, k, 5.0) == pytest.approx(938.2, abs=0.5)
    assert arl_siegmund(k, k, 5.0) == pytest.approx((5.0 + 1.166) ** 2)
    assert arl_siegmund(1.0, k, 5.0) < arl_siegmund(0.5, k, 5.0) < arl_siegmund(0.0, k, 5.0)
    h = decision_interval(500_000.0, k)
    assert arl_siegmund(0.0, k, h) == pytest.approx(6 * 500_000.0, rel=1e-6)
    assert h == pytest.approx(13.05, abs=0.01)
    # the station's h: above Siegmund's for an exactly known reference (docstring)
    assert DEFAULT_PARAMS.h > h


BAD = [
    (np.zeros((300, 3)), DEFAULT_PARAMS, "deviation_mm", "shape"),
    (np.zeros((300, 0, 3)), DEFAULT_PARAMS, "deviation_mm", "shape"),
    (np.zeros((300, 1, 2)), DEFAULT_PARAMS, "deviation_mm", "shape"),
    (np.full((300, 1, 3), np.nan), DEFAULT_PARAMS, "deviation_mm", "finite"),
    (np.zeros((300, 1, 3)), CusumParams(0.0, 16.0, M, L, 5e5), "k", "positive"),
    (np.zeros((300, 1, 3)), CusumParams(0.5, float("inf"), M, L, 5e5), "h", "positive"),
    (np.zeros((300, 1, 3)), CusumParams(0.5, 16.0, 9, L, 5e5), "reference_products", "10"),
    (np.zeros((300, 1, 3)), CusumParams(0.5, 16.0, M, -1, 5e5), "lag_products", "negative"),
]


@pytest.mark.parametrize(("d", "params", "field", "message"), BAD)
def test_bad_input_names_its_field(
    d: np.ndarray, params: CusumParams, field: str, message: str
) -> None:
    with pytest.raises(InputError, match=message) as info:
        sensor_cusum(d, params)
    assert info.value.field == field


@pytest.mark.parametrize(
    ("arl0", "k", "sums", "field"),
    [
        (1.0, 0.5, 6, "arl0"),
        (float("nan"), 0.5, 6, "arl0"),
        (1e4, 0.0, 6, "k"),
        (1e4, 0.5, 0, "sums"),
    ],
)
def test_bad_arl_inputs_name_their_field(arl0: float, k: float, sums: int, field: str) -> None:
    with pytest.raises(InputError) as info:
        decision_interval(arl0, k, sums)
    assert info.value.field == field
