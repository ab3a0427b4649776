"""Has a sensor moved? A change-point test on its points' deviations across products.

A knocked stationary sensor moves every point it measures by the same rigid motion, from
one product on; the part-to-part variation of the line and the slow thermal drift of the
shop move them too, but not as a step. Per sensor, in product order, over the products
judged under its calibration in force (a recalibration is a known change and restarts the
test):

1. **Point scale.** Each of the sensor's points ``p`` and axes ``a`` (x, y, z of the
   deviation the store keeps, mm) gets a scale ``s_pa``: the moving-range sigma
   ``mean |d_t - d_t-1| / 1.128`` (Montgomery, *Introduction to Statistical Quality
   Control*, 7th ed., section 6.4, the individuals chart) of the first ``M`` products
   (the reference window). It weighs the points alike; a slow drift hardly moves it.
2. **Sensor statistic** per axis: ``y_a(t) = mean_p d_pa(t) / s_pa``, one number per
   product and axis (a rigid knock moves a sensor's points together).
3. **Standardised** against a moving reference: ``z_a(t) = (y_a(t) - m_a(t)) / s_a(t)``
   where ``m_a`` and ``s_a`` are the mean and the moving-range sigma of ``y_a`` over the
   ``M`` products that end ``L`` products before ``t`` (the first ``M`` while
   ``t < M + L``). A window that follows the line by ``L + M/2`` products absorbs a drift
   (0.1-0.4 mm a month on the simulated cell, a few hundredths of a sigma over a window)
   and not a step, which the CUSUM sees in its first ``L`` products.
4. **Two-sided tabular CUSUM** per axis (Page 1954, *Biometrika* 41; Montgomery, ch. 9.1):
   ``C+_t = max(0, C+_t-1 + z_t - k)``, ``C-_t = max(0, C-_t-1 - z_t - k)``, started at 0
   after the reference window. The sensor has **changed** at the first product where one
   of its six sums exceeds the decision interval ``h``; from there its reference is
   frozen (the window at the alarm), so the sums keep growing while the sensor stays
   moved.
5. **Change point**: the product after the last one at which the crossing sum was zero
   (Montgomery's estimate, section 9.1.3); **shift**: the mean deviation of its points
   from that product on (to the last product given) less their mean over the frozen
   reference, per axis, mm.

``k`` and ``h``: ``k = 0.5`` (the half-shift for one sigma of ``z``); ``h`` for an
in-control average run length ``ARL0 >= 500,000`` products per sensor (its six one-sided
sums together). Siegmund's approximation (Montgomery eq. 9.22),
``ARL = (exp(-2 D b) + 2 D b - 1) / (2 D^2)``, ``D = delta - k``, ``b = h + 1.166``, gives
``h = 13.05`` for a reference known exactly (:func:`decision_interval`); the moving
reference of ``M = 200`` products is estimated, which shortens the run lengths, so ``h`` is
set by simulating this very test on independent normal deviations: ``h = 16`` gives 6
alarms in 4.86 million in-control products (ARL0 ~ 800,000; ``h = 14``: 123,000). A month
of 3,000 products on the paper's 11 sensors then expects 0.04 false alarms, a year of
100,000 products 1.4. A step of one sigma of ``z`` is signalled after 29 products
(median; 45 at the 90th percentile), of two sigmas after about 10. The figures on the
simulated cell are in ``docs/dashboard.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray

#: Statuses of a sensor's test.
IN_CONTROL, CHANGED, NOT_ENOUGH = "in control", "changed", "not enough products"

#: d2 of a moving range of two (Montgomery, Appendix VI): sigma = mean moving range / d2.
D2 = 1.128

#: Scales under this (mm, or standardised units) are raised to it: a noise-free axis
#: would otherwise divide by zero.
MIN_SCALE = 1e-3

#: One-sided sums per sensor: up and down on x, y and z.
SUMS_PER_SENSOR = 6


def arl_siegmund(delta: float, k: float, h: float) -> float:
    """Siegmund's average run length of a one-sided CUSUM (Montgomery eq. 9.22).

    Parameters
    ----------
    delta : float
        The mean of the standardised statistic (0 in control), sigmas.
    k, h : float
        Reference value and decision interval, sigmas.
    """
    d, b = delta - k, h + 1.166
    if abs(d) < 1e-9:
        return b * b
    return (math.exp(-2.0 * d * b) + 2.0 * d * b - 1.0) / (2.0 * d * d)


def decision_interval(arl0: float, k: float, sums: int = SUMS_PER_SENSOR) -> float:
    """The ``h`` that gives each of ``sums`` one-sided CUSUMs an in-control ARL of
    ``sums * arl0`` (Siegmund), so their first alarm comes after ``arl0`` on average.

    Raises
    ------
    InputError
        ``arl0`` under 2 (``arl0``), ``k`` not positive (``k``), ``sums`` under 1.
    """
    if not math.isfinite(arl0) or arl0 < 2.0:
        raise InputError("the in-control ARL must be at least 2 products", "arl0")
    if not math.isfinite(k) or k <= 0.0:
        raise InputError("the reference value k must be positive", "k")
    if sums < 1:
        raise InputError("at least one one-sided sum", "sums")
    target, lo, hi = arl0 * sums, 0.0, 1.0
    while arl_siegmund(0.0, k, hi) < target:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if arl_siegmund(0.0, k, mid) < target else (lo, mid)
    return hi


@dataclass(frozen=True)
class CusumParams:
    """The test's settings.

    Attributes
    ----------
    k : float
        Reference value, sigmas of ``z``.
    h : float
        Decision interval, sigmas of ``z``.
    reference_products : int
        ``M``: the reference window, products (also the fewest a sensor needs).
    lag_products : int
        ``L``: how far behind the product the moving reference ends, products.
    arl0 : float
        The in-control ARL per sensor ``h`` was chosen for, products.
    """

    k: float
    h: float
    reference_products: int
    lag_products: int
    arl0: float


#: The station's test: ``h`` measured for ARL0 >= 500,000 products (module docstring).
DEFAULT_PARAMS = CusumParams(k=0.5, h=18.0, reference_products=200, lag_products=25, arl0=5e5)


@dataclass(frozen=True)
class SensorCusum:
    """One sensor's test over its products (in the order given).

    Attributes
    ----------
    status : str
        ``"in control"``, ``"changed"`` or ``"not enough products"``.
    upper, lower : ndarray, shape (n, 3)
        ``C+`` and ``C-`` per product and axis; NaN over the reference window (all NaN
        with too few products).
    alarm_index : int or None
        The first product whose sum exceeded ``h``.
    change_index : int or None
        The estimated first product of the change.
    axis : int or None
        The axis (0, 1, 2: x, y, z) of the crossing sum.
    shift_mm : ndarray, shape (3,), or None
        The mean shift of the sensor's points since the change point, per axis, mm.
    """

    status: str
    upper: FloatArray
    lower: FloatArray
    alarm_index: int | None
    change_index: int | None
    axis: int | None
    shift_mm: FloatArray | None


def _check(deviation_mm: FloatArray, params: CusumParams) -> FloatArray:
    d = np.asarray(deviation_mm, dtype=float)
    if d.ndim != 3 or d.shape[1] < 1 or d.shape[2] != 3:
        raise InputError(
            f"deviation_mm must be (products, points, 3), got shape {d.shape}", "deviation_mm"
        )
    if not np.all(np.isfinite(d)):
        raise InputError("deviation_mm must be finite", "deviation_mm")
    for name, value in (("k", params.k), ("h", params.h)):
        if not math.isfinite(value) or value <= 0.0:
            raise InputError(f"{name} must be a positive number", name)
    if params.reference_products < 10:
        raise InputError("the reference window needs at least 10 products", "reference_products")
    if params.lag_products < 0:
        raise InputError("the lag cannot be negative", "lag_products")
    return d


def _mr_sigma(values: FloatArray) -> FloatArray:
    """Moving-range sigma per column of ``values`` (n, c), raised to ``MIN_SCALE``."""
    sigma = np.mean(np.abs(np.diff(values, axis=0)), axis=0) / D2
    return np.maximum(sigma, MIN_SCALE)


def _cusum(z: FloatArray, k: float, start: FloatArray) -> FloatArray:
    """``C_t = max(0, C_t-1 + z_t - k)`` per column from ``C_-1 = start``, in closed form:
    with ``S`` the running sum of ``z - k``, ``C_t = S_t - min(-start, min_j<=t S_j)``."""
    s = np.cumsum(z - k, axis=0)
    return s - np.minimum(-start, np.minimum.accumulate(s, axis=0))


def sensor_cusum(deviation_mm: FloatArray, params: CusumParams = DEFAULT_PARAMS) -> SensorCusum:
    """Steps 1-5 of the module docstring for one sensor.

    Parameters
    ----------
    deviation_mm : ndarray, shape (n, m, 3)
        Per product (in order) and each of the sensor's ``m`` points, its deviation per
        axis, mm.
    params : CusumParams

    Raises
    ------
    InputError
        A deviation array of another shape or not finite (``deviation_mm``); ``k``, ``h``
        not positive, a reference window under 10 products, a negative lag (their names).
    """
    d = _check(deviation_mm, params)
    n, M, L = len(d), params.reference_products, params.lag_products
    upper, lower = np.full((n, 3), np.nan), np.full((n, 3), np.nan)
    if n <= M:
        return SensorCusum(NOT_ENOUGH, upper, lower, None, None, None, None)
    y = np.mean(d / _mr_sigma(d[:M].reshape(M, -1)).reshape(1, -1, 3), axis=1)
    t = np.arange(M, n)
    ends = np.maximum(M, t - L)
    mean, sigma = _moving_reference(y, ends, M)
    z = (y[M:] - mean) / sigma
    up, down = _cusum(z, params.k, np.zeros(3)), _cusum(-z, params.k, np.zeros(3))
    crossed = np.flatnonzero(np.any((up > params.h) | (down > params.h), axis=1))
    if len(crossed) == 0:
        upper[M:], lower[M:] = up, down
        return SensorCusum(IN_CONTROL, upper, lower, None, None, None, None)
    a = int(crossed[0])
    frozen_end = int(ends[a])
    z_after = (y[M + a + 1 :] - mean[a]) / sigma[a]
    up[a + 1 :] = _cusum(z_after, params.k, up[a])
    down[a + 1 :] = _cusum(-z_after, params.k, down[a])
    upper[M:], lower[M:] = up, down
    over = np.concatenate([up[a] - params.h, down[a] - params.h])
    side = int(np.argmax(over))
    sums, axis = (up, side) if side < 3 else (down, side - 3)
    zeros = np.flatnonzero(sums[: a + 1, axis] == 0.0)
    change = M + (int(zeros[-1]) + 1 if len(zeros) else 0)
    alarm = M + a
    reference = d[frozen_end - M : frozen_end]
    shift = np.mean(d[change:].mean(axis=0) - reference.mean(axis=0), axis=0)
    return SensorCusum(CHANGED, upper, lower, alarm, change, axis, shift)


def _moving_reference(y: FloatArray, ends: np.ndarray, M: int) -> tuple[FloatArray, FloatArray]:
    """Mean and moving-range sigma of ``y`` (n, 3) over the windows ``[end - M, end)``."""
    zero = np.zeros((1, y.shape[1]))
    sums = np.concatenate([zero, np.cumsum(y, axis=0)])
    ranges = np.concatenate([zero, zero, np.cumsum(np.abs(np.diff(y, axis=0)), axis=0)])
    starts = ends - M
    mean = (sums[ends] - sums[starts]) / M
    # the ranges |y_i - y_i-1| with both products in the window: i in (start, end)
    sigma = (ranges[ends] - ranges[starts + 1]) / ((M - 1) * D2)
    return mean, np.maximum(sigma, MIN_SCALE)
