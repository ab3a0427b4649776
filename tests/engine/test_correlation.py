"""Hybrid-against-CMM statistics (section 4.3, Table 1) against scipy and statsmodels."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import stats
from statsmodels.stats.diagnostic import lilliefors

from backend.engine import correlation


def test_vector_agreement_matches_scipy_and_statsmodels() -> None:
    rng = np.random.default_rng(3)
    measured = rng.normal(0.0, 0.3, 30)
    hybrid = 0.9 * measured + 0.2 + rng.normal(0.0, 0.05, 30)
    got = correlation.vector_agreement(hybrid, measured)
    line = stats.linregress(measured, hybrid)
    assert got.correlation == pytest.approx(stats.pearsonr(hybrid, measured)[0], rel=1e-12)
    assert got.slope == pytest.approx(line.slope, rel=1e-12)
    assert got.intercept_mm == pytest.approx(line.intercept, rel=1e-12)
    deviation = hybrid - measured
    assert got.mean_deviation_mm == pytest.approx(deviation.mean(), rel=1e-12)
    assert got.std_deviation_mm == pytest.approx(deviation.std(ddof=1), rel=1e-12)
    d, p = lilliefors(deviation, pvalmethod="table")
    assert got.lilliefors_d == pytest.approx(d, rel=1e-9)
    assert got.lilliefors_p == pytest.approx(p, rel=1e-9)


@pytest.mark.parametrize(
    ("hybrid", "measured", "expected"),
    [
        # No pairs: nothing is defined.
        ([], [], (None, None, None, None, None, None, None)),
        # One pair: only its deviation.
        ([0.5], [0.2], (None, None, None, 0.3, None, None, None)),
        # A CMM that does not vary: no r, no line; three pairs: no Lilliefors test.
        (
            [0.1, 0.2, 0.4],
            [0.0, 0.0, 0.0],
            (None, None, None, 0.7 / 3, float(np.std([0.1, 0.2, 0.4], ddof=1)), None, None),
        ),
    ],
)
def test_vector_agreement_degenerate(
    hybrid: list[float], measured: list[float], expected: tuple[float | None, ...]
) -> None:
    got = correlation.vector_agreement(np.array(hybrid), np.array(measured))
    assert dataclasses.astuple(got) == pytest.approx(expected)


def test_capability() -> None:
    assert correlation.capability(1.0, 0.25, 0.1) == pytest.approx((2 / 0.6, 0.75 / 0.3))
    assert correlation.capability(1.0, 0.25, 0.0) == (None, None)
    assert correlation.capability(1.0, None, 0.1) == (None, None)


def test_table_1_bins_on_their_edges() -> None:
    # Edges belong where Table 1 puts them: [0, 0.1], (0.1, 0.2], ... and > 0.9, [0.8, 0.9].
    assert [correlation.deviation_bin(v) for v in (0.0, 0.1, 0.15, 0.2, 0.3, 0.5, 0.51)] == [
        0, 0, 1, 1, 2, 3, 4,
    ]  # fmt: skip
    assert [correlation.correlation_bin(r) for r in (0.95, 0.9, 0.8, 0.79, 0.7, 0.6, 0.59)] == [
        0, 1, 1, 2, 2, 3, 4,
    ]  # fmt: skip
    rows = correlation.table_1_bins(
        [0.05, 0.15, 0.6, 0.7], correlation.DEVIATION_BINS, correlation.deviation_bin, "range_mm"
    )
    assert [row["count"] for row in rows] == [1, 1, 0, 0, 2]
    assert rows[4] == {"range_mm": [0.5, None], "count": 2, "rate": 0.5}
    empty = correlation.table_1_bins(
        [], correlation.CORRELATION_BINS, correlation.correlation_bin, "range"
    )
    assert [row["rate"] for row in empty] == [0.0] * 5


def test_lilliefors_p_by_size_is_statsmodels_table() -> None:
    rng = np.random.default_rng(4)
    samples = {"a": rng.normal(size=10), "b": rng.normal(size=30), "c": rng.normal(size=12)}
    tests = {key: lilliefors(s, pvalmethod="table")[0] for key, s in samples.items()}
    got = correlation.lilliefors_p_by_size(
        {key: (tests[key], len(s)) for key, s in samples.items()} | {"short": (0.2, 3)}
    )
    assert set(got) == {"a", "b", "c"}
    for key, s in samples.items():
        assert got[key] == pytest.approx(lilliefors(s, pvalmethod="table")[1], rel=1e-12)
