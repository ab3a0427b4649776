"""Hybrid against CMM, the statistics the quality dashboard shows (section 4.3, Table 1).

For one vector (feature point x axis), the hybrid values ``x_i`` (compensated, Eq. 25)
and the CMM's ``X_i`` of the same products, relative to the nominal (mm):

1. Pearson's r of ``x`` and ``X`` (Eq. 26), by :func:`backend.engine.accuracy.pearson_r`;
2. the least-squares line ``x = slope X + intercept`` (the scatter of the paper's Figure 5);
3. the deviations ``d_i = x_i - X_i``, their mean and sample standard deviation (the
   fitted normal of Figure 6), and Lilliefors' D of the ``d_i`` with its p-value from
   statsmodels' table (the paper's refs. 22-23), by ``accuracy``'s functions.

The dashboard's Table 1 counts one mean deviation and one r per vector in the paper's
bins (:func:`table_1_bins`); Cp and Cpk judge a point's spread against its tolerance
(:func:`capability`). Pure functions; the database computes the sums they start from.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from statsmodels.stats._lilliefors import get_lilliefors_table

from backend.engine.accuracy import (
    MIN_PRODUCTS_LILLIEFORS,
    lilliefors_pvalue,
    lilliefors_statistic,
    pearson_r,
)
from backend.engine.frames import FloatArray

K = TypeVar("K")

#: Table 1's deviation bins on |mean deviation| (mm), as the contract reports them.
DEVIATION_BINS: tuple[tuple[float | None, float | None], ...] = (
    (0.0, 0.1),
    (0.1, 0.2),
    (0.2, 0.3),
    (0.3, 0.5),
    (0.5, None),
)
#: Table 1's correlation bins: r > 0.9, [0.8, 0.9], [0.7, 0.8), [0.6, 0.7), < 0.6.
CORRELATION_BINS: tuple[tuple[float | None, float | None], ...] = (
    (0.9, None),
    (0.8, 0.9),
    (0.7, 0.8),
    (0.6, 0.7),
    (None, 0.6),
)


def capability(tol: float, mean: float | None, std: float | None) -> tuple[Any, Any]:
    """``(Cp, Cpk)`` of a process of ``mean`` and ``std`` against ``+/- tol``:
    ``Cp = 2 tol / 6 sigma``, ``Cpk = (tol - |mean|) / 3 sigma``; ``(None, None)`` without
    a spread."""
    if mean is None or std is None or std <= 0:
        return None, None
    return 2 * tol / (6 * std), (tol - abs(mean)) / (3 * std)


def deviation_bin(abs_deviation_mm: float) -> int:
    """Table 1 row of a |mean deviation|: [0, 0.1], (0.1, 0.2], (0.2, 0.3], (0.3, 0.5], > 0.5."""
    for k, upper in enumerate((0.1, 0.2, 0.3, 0.5)):
        if abs_deviation_mm <= upper:
            return k
    return 4


def correlation_bin(r: float) -> int:
    """Table 1 row of a correlation: > 0.9, [0.8, 0.9], [0.7, 0.8), [0.6, 0.7), < 0.6."""
    if r > 0.9:
        return 0
    for k, lower in enumerate((0.8, 0.7, 0.6), start=1):
        if r >= lower:
            return k
    return 4


def table_1_bins(
    values: list[float],
    ranges: tuple[tuple[float | None, float | None], ...],
    row_of: Callable[[float], int],
    key: str,
) -> list[dict[str, Any]]:
    """Count and rate of ``values`` per row of ``ranges`` (``row_of`` picks the row), each
    row with its range under ``key``."""
    counts = [0] * len(ranges)
    for v in values:
        counts[row_of(v)] += 1
    total = len(values)
    return [
        {key: [lo, hi], "count": c, "rate": c / total if total else 0.0}
        for (lo, hi), c in zip(ranges, counts, strict=True)
    ]


def lilliefors_p_by_size(tests: dict[K, tuple[Any, Any]]) -> dict[K, float]:
    """p-values of Lilliefors' ``(D, n)`` statistics keyed by vector, one lookup of
    statsmodels' table per sample size; samples under 4 get none."""
    table = get_lilliefors_table("norm")
    by_n: dict[int, list[tuple[K, float]]] = {}
    for key, (d_stat, m) in tests.items():
        if d_stat is not None and m >= MIN_PRODUCTS_LILLIEFORS:
            by_n.setdefault(int(m), []).append((key, float(d_stat)))
    out = {}
    for m, items in by_n.items():
        probabilities = np.atleast_1d(table.prob(np.array([d for _, d in items]), m))
        out.update({key: float(p) for (key, _), p in zip(items, probabilities, strict=True)})
    return out


@dataclass(frozen=True)
class VectorAgreement:
    """One vector's hybrid against CMM (``None`` where the data do not define a value)."""

    correlation: float | None
    slope: float | None
    intercept_mm: float | None
    mean_deviation_mm: float | None
    std_deviation_mm: float | None
    lilliefors_d: float | None
    lilliefors_p: float | None


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def vector_agreement(hybrid: FloatArray, measured: FloatArray) -> VectorAgreement:
    """Eq. 26 r, the least-squares line and the deviations' normal fit of one vector.

    Parameters
    ----------
    hybrid, measured : ndarray, shape (n,)
        Hybrid and CMM values of the same products, relative to the nominal (mm).
    """
    n = len(hybrid)
    r = slope = intercept = mean = std = d_stat = p = None
    if n >= 2:
        r = _finite(float(pearson_r(hybrid, measured)))
        spread = float(np.sum((measured - measured.mean()) ** 2))
        if spread > 0:
            slope = float(np.sum((measured - measured.mean()) * (hybrid - hybrid.mean())) / spread)
            intercept = float(hybrid.mean() - slope * measured.mean())
        deviation = hybrid - measured
        mean, std = float(deviation.mean()), float(deviation.std(ddof=1))
        if n >= MIN_PRODUCTS_LILLIEFORS:
            d = lilliefors_statistic(deviation[:, None])
            d_stat = _finite(float(d[0]))
            p = _finite(float(lilliefors_pvalue(d, n)[0]))
    elif n == 1:
        mean = float(hybrid[0] - measured[0])
    return VectorAgreement(r, slope, intercept, mean, std, d_stat, p)
