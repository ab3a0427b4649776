"""Accuracy against the CMM: Eq. 26, Table 1 bins, Lilliefors (section 4.3)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from statsmodels.stats.diagnostic import lilliefors

from backend.engine.accuracy import (
    evaluate_accuracy,
    lilliefors_statistic,
    pearson_r,
)
from backend.engine.errors import InputError
from tests.utils.synthetic import products

NAMES = [f"P{k:02d}" for k in range(58)]


def test_pearson_r_is_eq26() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(30, 58, 3))
    X = 0.7 * x + rng.normal(size=x.shape)
    r = pearson_r(x, X)
    for k, a in [(0, 0), (13, 2), (57, 1)]:
        xi, Xi = x[:, k, a], X[:, k, a]
        n = len(xi)
        eq26 = (n * np.sum(xi * Xi) - xi.sum() * Xi.sum()) / (
            np.sqrt(n * np.sum(xi**2) - xi.sum() ** 2) * np.sqrt(n * np.sum(Xi**2) - Xi.sum() ** 2)
        )
        assert np.isclose(r[k, a], eq26)
        assert np.isclose(r[k, a], stats.pearsonr(xi, Xi)[0])


def test_lilliefors_matches_statsmodels() -> None:
    rng = np.random.default_rng(1)
    samples = np.column_stack(
        [rng.normal(size=30), rng.exponential(size=30), rng.uniform(size=30), rng.normal(size=30)]
    )
    d = lilliefors_statistic(samples)
    result = evaluate_accuracy(
        ["a", "b"], samples.reshape(30, 2, 2)[..., [0, 1, 0]], np.zeros((30, 2, 3))
    )
    for j in range(4):
        assert np.isclose(d[j], lilliefors(samples[:, j], pvalmethod="table")[0])
    dev = samples.reshape(30, 2, 2)[..., [0, 1, 0]].reshape(30, -1)
    expected_p = [lilliefors(dev[:, j], pvalmethod="table")[1] for j in range(6)]
    assert np.allclose(result.lilliefors_p.ravel(), expected_p)


def test_exactly_compensated_products_are_all_in_the_best_bins() -> None:
    hybrid, cmm, bias = products(0, 30, 58, bias_mm=3.0, part_sigma_mm=0.4, noise_mm=0.0)
    result = evaluate_accuracy(NAMES, hybrid, cmm, -bias).as_contract()
    assert [b["count"] for b in result["deviation_bins"]] == [174, 0, 0, 0, 0]
    assert [b["count"] for b in result["correlation_bins"]] == [174, 0, 0, 0, 0]
    assert np.allclose(result["offsets_mm"], -bias)
    first = result["per_vector"][0]
    assert first["point"] == "P00" and first["axis"] == "x"
    assert abs(first["mean_deviation_mm"]) < 1e-9 and np.isclose(first["correlation"], 1.0)
    assert [v["axis"] for v in result["per_vector"][:4]] == ["x", "y", "z", "x"]


def test_table1_bins_follow_the_contract_edges() -> None:
    # One point per product, each axis a constructed mean deviation; CMM varies so r exists.
    deviations = [0.0, 0.1, 0.1000001, 0.2, 0.3, 0.30000000000000004, 0.3001, 0.5, 0.5001]
    n = 4
    cmm = np.tile(np.arange(n, dtype=float)[:, None, None], (1, len(deviations), 3))
    hybrid = cmm.copy()
    hybrid[:, :, 0] += np.array(deviations)
    hybrid[:, :, 1] -= np.array(deviations)
    names = [f"D{k}" for k in range(len(deviations))]
    bins = evaluate_accuracy(names, hybrid, cmm).as_contract()["deviation_bins"]
    # |d| per vector: x and y give each deviation twice, z gives 0 nine times; values
    # within rounding of an edge (0.30000000000000004) count as on it.
    assert [b["count"] for b in bins] == [2 * 2 + 9, 2 * 2, 2 * 2, 2 * 2, 2 * 1]
    assert [b["label"] for b in bins] == [
        "[0, 0.1]",
        "(0.1, 0.2]",
        "(0.2, 0.3]",
        "(0.3, 0.5]",
        "> 0.5",
    ]
    assert bins[-1]["range_mm"] == [0.5, None]
    assert np.isclose(sum(b["rate"] for b in bins), 1.0)


def test_correlation_bins_follow_the_contract_edges() -> None:
    # Build hybrid = CMM + noise with exact target correlations per vector.
    targets = [0.95, 0.9, 0.85, 0.8, 0.75, 0.7, 0.65, 0.6, 0.3]
    n = 40
    rng = np.random.default_rng(3)
    cmm = np.zeros((n, len(targets), 3))
    hybrid = np.zeros_like(cmm)
    for k, r in enumerate(targets):
        for a in range(3):
            u, v = rng.normal(size=n), rng.normal(size=n)
            u = (u - u.mean()) / u.std()
            v = v - u * (u @ v) / (u @ u)
            v = (v - v.mean()) / v.std()
            cmm[:, k, a] = u
            hybrid[:, k, a] = r * u + np.sqrt(1 - r**2) * v
    names = [f"R{k}" for k in range(len(targets))]
    result = evaluate_accuracy(names, hybrid, cmm)
    assert np.allclose(result.correlation, np.array(targets)[:, None], atol=1e-9)
    counts = [b["count"] for b in result.as_contract()["correlation_bins"]]
    # > 0.9: 0.95; [0.8, 0.9]: 0.9, 0.85, 0.8; [0.7, 0.8): 0.75, 0.7; [0.6, 0.7): 0.65, 0.6.
    assert counts == [3, 9, 6, 6, 3]


def test_offsets_come_from_uncompensated_values_and_compensation_is_applied() -> None:
    hybrid, cmm, _ = products(4, 12, 10, bias_mm=1.0, part_sigma_mm=0.3, noise_mm=0.05)
    offsets = np.full((10, 3), 0.25)
    result = evaluate_accuracy(NAMES[:10], hybrid, cmm, offsets)
    assert np.allclose(result.offsets_mm, np.mean(cmm - hybrid, axis=0))
    assert np.allclose(result.mean_deviation_mm, np.mean(hybrid + 0.25 - cmm, axis=0))


def test_constant_values_and_few_products_give_none_not_nan() -> None:
    cmm = np.zeros((3, 2, 3))
    hybrid = cmm + 0.05
    answer = evaluate_accuracy(["a", "b"], hybrid, cmm).as_contract()
    assert all(v["correlation"] is None for v in answer["per_vector"])
    assert all(v["lilliefors_p"] is None for v in answer["per_vector"])
    assert answer["correlation_bins"][-1]["count"] == 6
    assert any("do not vary" in w for w in answer["warnings"])
    assert any("Lilliefors' test needs at least 4" in w for w in answer["warnings"])


def test_bad_inputs_name_their_field() -> None:
    hybrid, cmm, _ = products(5, 5, 3, 0.2, 0.3, 0.05)
    with pytest.raises(InputError, match="2 point names for 3") as info:
        evaluate_accuracy(["a", "b"], hybrid, cmm)
    assert info.value.field == "points"
    with pytest.raises(InputError, match="unique") as info:
        evaluate_accuracy(["a", "a", "b"], hybrid, cmm)
    assert info.value.field == "points"
    with pytest.raises(InputError) as info:
        evaluate_accuracy(["a", "b", "c"], hybrid, cmm[:4])
    assert info.value.field == "cmm_mm"
    with pytest.raises(InputError) as info:
        evaluate_accuracy(["a", "b", "c"], hybrid, cmm, np.zeros((2, 3)))
    assert info.value.field == "offsets_mm"
