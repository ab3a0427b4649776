"""Accuracy of the hybrid system against the CMM (the paper's section 4.3, Eq. 26, Table 1).

For each vector (feature point x axis) over the n products:

- the deviation is (compensated, Eq. 25) hybrid minus CMM; Table 1 counts one deviation
  per vector, the mean over the products (ERRATA), in the bins ``|d|`` in [0, 0.1],
  (0.1, 0.2], (0.2, 0.3], (0.3, 0.5], > 0.5 mm;
- the Pearson correlation r of hybrid and CMM values (Eq. 26), in the bins r > 0.9,
  [0.8, 0.9], [0.7, 0.8), [0.6, 0.7), < 0.6;
- Lilliefors' test of normality of the n per-product deviations (the paper's refs. 22-23),
  with the p-value from statsmodels' simulated table (``pvalmethod="table"``: 10^7
  simulations, p clipped to [0.001, 0.99]). The statistic is computed for all vectors at
  once; it equals ``statsmodels.stats.diagnostic.lilliefors`` (the tests check that),
  whose per-call route is too slow for every vector of a product series
  (``docs/engine.md``).

Values within 1e-9 mm (deviations) or 1e-12 (r) of a bin edge are binned as if on it, so
that a deviation meant to be 0.3 mm, computed as 0.30000000000000004, lands in (0.2, 0.3].
A vector whose values do not vary has no correlation (``None``), counted in "< 0.6" with a
warning; fewer than 4 products give no Lilliefors p-value (``None``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import ndtr

from backend.engine.compensation import check_products, compensate, offsets_from_products
from backend.engine.errors import InputError
from backend.engine.frames import AXES, FloatArray

#: Table 1's deviation bins: (lo, hi, lo_closed, hi_closed, label), |d| in mm.
DEVIATION_BINS = (
    (0.0, 0.1, True, True, "[0, 0.1]"),
    (0.1, 0.2, False, True, "(0.1, 0.2]"),
    (0.2, 0.3, False, True, "(0.2, 0.3]"),
    (0.3, 0.5, False, True, "(0.3, 0.5]"),
    (0.5, np.inf, False, False, "> 0.5"),
)
#: Table 1's correlation bins: (lo, hi, lo_closed, hi_closed, label).
CORRELATION_BINS = (
    (0.9, 1.0, False, True, "> 0.9"),
    (0.8, 0.9, True, True, "[0.8, 0.9]"),
    (0.7, 0.8, True, False, "[0.7, 0.8)"),
    (0.6, 0.7, True, False, "[0.6, 0.7)"),
    (-1.0, 0.6, True, False, "< 0.6"),
)
LILLIEFORS_PVALMETHOD = "table"
MIN_PRODUCTS_LILLIEFORS = 4
MIN_PRODUCTS_CORRELATION = 3


@dataclass(frozen=True)
class AccuracyResult:
    """Per-vector deviations, correlations and normality, and the Table 1 bins.

    Attributes
    ----------
    points : tuple of str, length P
    mean_deviation_mm : ndarray, shape (P, 3)
        Mean over the products of (compensated) hybrid minus CMM.
    std_deviation_mm : ndarray, shape (P, 3)
        Their standard deviation over the products (ddof=1; 0 for one product).
    correlation : ndarray, shape (P, 3)
        Pearson r (Eq. 26); NaN where undefined (reported as ``None``).
    lilliefors_p : ndarray, shape (P, 3)
        NaN where undefined (reported as ``None``).
    deviation_counts, correlation_counts : tuple of int
        Counts per bin of ``DEVIATION_BINS`` and ``CORRELATION_BINS``.
    offsets_mm : ndarray, shape (P, 3)
        Eq. 24 offsets from the uncompensated hybrid values.
    warnings : tuple of str
    """

    points: tuple[str, ...]
    mean_deviation_mm: FloatArray
    std_deviation_mm: FloatArray
    correlation: FloatArray
    lilliefors_p: FloatArray
    deviation_counts: tuple[int, ...]
    correlation_counts: tuple[int, ...]
    offsets_mm: FloatArray
    warnings: tuple[str, ...]

    def as_contract(self) -> dict[str, Any]:
        """The contract's accuracy answer (JSON-safe: no NaN, no infinity)."""
        total = 3 * len(self.points)

        def bins(spec, counts, key):
            return [
                {
                    key: [lo, None if np.isinf(hi) else hi],
                    "label": label,
                    "count": int(c),
                    "rate": c / total,
                }
                for (lo, hi, _, _, label), c in zip(spec, counts, strict=True)
            ]

        def maybe(v: float) -> float | None:
            return None if np.isnan(v) else float(v)

        per_vector = [
            {
                "point": name,
                "axis": axis,
                "mean_deviation_mm": float(self.mean_deviation_mm[k, a]),
                "std_deviation_mm": float(self.std_deviation_mm[k, a]),
                "correlation": maybe(self.correlation[k, a]),
                "lilliefors_p": maybe(self.lilliefors_p[k, a]),
            }
            for k, name in enumerate(self.points)
            for a, axis in enumerate(AXES)
        ]
        return {
            "deviation_bins": bins(DEVIATION_BINS, self.deviation_counts, "range_mm"),
            "correlation_bins": bins(CORRELATION_BINS, self.correlation_counts, "range"),
            "per_vector": per_vector,
            "offsets_mm": [[float(v) for v in row] for row in self.offsets_mm],
            "warnings": list(self.warnings),
        }


def pearson_r(x: FloatArray, X: FloatArray) -> FloatArray:
    """Eq. 26 along axis 0: r of hybrid ``x`` and CMM ``X`` (n, ...) -> (...); NaN where
    either does not vary."""
    dx = x - x.mean(axis=0)
    dX = X - X.mean(axis=0)
    num = np.sum(dx * dX, axis=0)
    den = np.sqrt(np.sum(dx * dx, axis=0) * np.sum(dX * dX, axis=0))
    # A spread below 1e-12 of the values' size is rounding, not variation.
    scale = np.maximum(np.abs(x).max(axis=0), np.abs(X).max(axis=0)) + 1.0
    varies = (np.sqrt(np.sum(dx * dx, axis=0)) > 1e-12 * scale) & (
        np.sqrt(np.sum(dX * dX, axis=0)) > 1e-12 * scale
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(varies, num / np.where(varies, den, 1.0), np.nan)
    return np.clip(r, -1.0, 1.0)


def lilliefors_statistic(samples: FloatArray) -> FloatArray:
    """Lilliefors' D (KS distance to the normal with the sample's mean and ddof=1 standard
    deviation) for each column of ``samples`` (n, m) -> (m,); NaN where constant."""
    n = samples.shape[0]
    std = samples.std(axis=0, ddof=1)
    ok = std > 1e-12 * (np.abs(samples).max(axis=0) + 1.0)
    z = np.sort((samples - samples.mean(axis=0)) / np.where(ok, std, 1.0), axis=0)
    cdf = ndtr(z)
    i = np.arange(1, n + 1)[:, None]
    d_plus = np.max(i / n - cdf, axis=0)
    d_minus = np.max(cdf - (i - 1) / n, axis=0)
    return np.where(ok, np.maximum(d_plus, d_minus), np.nan)


def lilliefors_pvalue(d: FloatArray, n: int) -> FloatArray:
    """p-values of Lilliefors' D for samples of n, from statsmodels' table."""
    from statsmodels.stats._lilliefors import get_lilliefors_table

    table = get_lilliefors_table(dist="norm")
    p = np.full(d.shape, np.nan)
    ok = ~np.isnan(d)
    if np.any(ok):
        p[ok] = np.asarray(table.prob(d[ok], n), dtype=float)
    return p


def _bin_counts(values: FloatArray, spec, tolerance: float) -> tuple[int, ...]:
    counts = []
    for lo, hi, lo_closed, hi_closed, _ in spec:
        above = values >= lo - tolerance if lo_closed else values > lo + tolerance
        below = values <= hi + tolerance if hi_closed else values < hi - tolerance
        counts.append(int(np.sum(above & below)))
    return tuple(counts)


def evaluate_accuracy(
    points: Sequence[str],
    hybrid_mm: FloatArray,
    cmm_mm: FloatArray,
    offsets_mm: FloatArray | None = None,
) -> AccuracyResult:
    """Deviation, correlation and normality per vector, and the Table 1 bins.

    Parameters
    ----------
    points : sequence of str, length P
        Feature point names, unique.
    hybrid_mm, cmm_mm : ndarray, shape (n, P, 3)
        The same n products by the hybrid system (uncompensated) and the CMM, work frame.
    offsets_mm : ndarray, shape (P, 3), optional
        When given, hybrid values are compensated first (Eq. 25).

    Raises
    ------
    InputError
        Bad shapes, non-finite values, duplicate or missing point names.
    """
    names = tuple(str(p) for p in points)
    if len(set(names)) != len(names):
        raise InputError("point names must be unique", "points")
    hybrid = check_products(hybrid_mm, "hybrid_mm")
    cmm = check_products(cmm_mm, "cmm_mm", hybrid.shape)
    n, P, _ = hybrid.shape
    if len(names) != P:
        raise InputError(f"{len(names)} point names for {P} points per product", "points")
    compensated = hybrid if offsets_mm is None else compensate(hybrid, offsets_mm)
    deviation = compensated - cmm
    mean_dev = deviation.mean(axis=0)
    std_dev = deviation.std(axis=0, ddof=1) if n > 1 else np.zeros((P, 3))
    warnings: list[str] = []
    if n >= MIN_PRODUCTS_CORRELATION:
        r = pearson_r(compensated, cmm)
        flat = [f"{names[k]}.{AXES[a]}" for k, a in zip(*np.nonzero(np.isnan(r)), strict=True)]
        if flat:
            warnings.append(
                f"no correlation where the values do not vary ({', '.join(flat[:10])}"
                f"{', ...' if len(flat) > 10 else ''}): counted as < 0.6"
            )
    else:
        r = np.full((P, 3), np.nan)
        warnings.append(f"{n} product(s): correlations need at least 3, all counted as < 0.6")
    if n >= MIN_PRODUCTS_LILLIEFORS:
        d = lilliefors_statistic(deviation.reshape(n, -1))
        p = lilliefors_pvalue(d, n).reshape(P, 3)
    else:
        p = np.full((P, 3), np.nan)
        warnings.append(f"{n} product(s): Lilliefors' test needs at least 4")
    r_binned = np.where(np.isnan(r), -1.0, r)
    return AccuracyResult(
        points=names,
        mean_deviation_mm=mean_dev,
        std_deviation_mm=std_dev,
        correlation=r,
        lilliefors_p=p,
        deviation_counts=_bin_counts(np.abs(mean_dev).ravel(), DEVIATION_BINS, 1e-9),
        correlation_counts=_bin_counts(r_binned.ravel(), CORRELATION_BINS, 1e-12),
        offsets_mm=offsets_from_products(hybrid, cmm),
        warnings=tuple(warnings),
    )
