"""Measurement system analysis (AIAG MSA): the Type-1 study and the gauge R&R by ANOVA,
against independent computations (statsmodels' ANOVA, the standard library's statistics)
on seeded data, exact answers on hand-made tables, and every refusal."""

from __future__ import annotations

import json
import math
import statistics
from typing import Any

import numpy as np
import pandas as pd
import pytest
import statsmodels.api as sm
from scipy import stats
from statsmodels.formula.api import ols

from backend.engine.contract import solve
from backend.engine.errors import InputError
from backend.engine.msa import gauge_rr, type1_study, verdict

# --- Type 1 -----------------------------------------------------------------------


def _type1_values(bias: float) -> list[float]:
    """25 values of a master part at 100 mm: 12 at -1, 12 at +1, one at 0, plus bias;
    mean 100 + bias, s = 1 exactly."""
    return [100.0 + bias + d for d in [-1.0] * 12 + [1.0] * 12 + [0.0]]


@pytest.mark.parametrize(
    ("bias", "cgk", "capable"),
    [(0.0, 4 / 3, True), (0.1, 3.9 / 3, False), (-0.1, 3.9 / 3, False), (5.0, -1 / 3, False)],
)
def test_type1_exact_on_a_hand_made_series(bias: float, cgk: float, capable: bool) -> None:
    # T = 40: Cg = 0.2 * 40 / (6 * 1) = 1.333... >= 1.33; Cgk = (4 - |bias|) / 3.
    result = type1_study(_type1_values(bias), 100.0, 40.0)
    assert result.n == 25
    assert result.mean_mm == pytest.approx(100.0 + bias, abs=1e-12)
    assert result.bias_mm == pytest.approx(bias, abs=1e-12)
    assert result.std_mm == pytest.approx(1.0, abs=1e-12)
    assert result.cg == pytest.approx(8 / 6, abs=1e-12)
    assert result.cgk == pytest.approx(cgk, abs=1e-12)
    assert result.capable is capable


def test_type1_against_the_standard_library_on_seeded_data() -> None:
    rng = np.random.default_rng(18)
    capable = []
    for n, sigma, bias in [(25, 0.004, 0.001), (50, 0.02, -0.015), (200, 0.1, 0.0)]:
        values = (12.5 + bias + sigma * rng.standard_normal(n)).tolist()
        mean = statistics.fmean(values)
        s = statistics.stdev(values)  # n - 1, pure Python
        result = type1_study(values, 12.5, 0.5)
        assert result.mean_mm == pytest.approx(mean, rel=1e-12)
        assert result.std_mm == pytest.approx(s, rel=1e-9)
        assert result.cg == pytest.approx(0.1 / (6 * s) * 1.0, rel=1e-9)
        assert result.cgk == pytest.approx((0.05 - abs(mean - 12.5)) / (3 * s), rel=1e-9)
        assert result.capable is (result.cg >= 1.33 and result.cgk >= 1.33)
        capable.append(result.capable)
    # s = 0.004 mm is capable against T = 0.5 mm (Cg about 4); 0.02 and 0.1 mm are not.
    assert capable == [True, False, False]


# --- gauge R&R --------------------------------------------------------------------

#: 4 parts x 3 repeats: part means 3, 11, 11, 15 (grand 10, deviations -7, 1, 1, 5:
#: sum of squares 76), each part +-1 around its mean (variance 1).
#: MS_parts = 3 * 76 / 3 = 76, MS_within = 1: EV = 1, PV = sqrt(75 / 3) = 5, TV = sqrt(26).
HAND_TABLE = [[2, 3, 4], [10, 11, 12], [10, 11, 12], [14, 15, 16]]


def test_grr_exact_on_a_hand_made_table() -> None:
    result = gauge_rr(HAND_TABLE, 60.0)
    assert (result.parts, result.repeats) == (4, 3)
    assert result.ms_parts_mm2 == 76.0 and result.ms_within_mm2 == 1.0
    assert (result.ev_mm, result.pv_mm, result.grr_mm) == (1.0, 5.0, 1.0)
    assert result.tv_mm == pytest.approx(math.sqrt(26), abs=1e-15)
    # 100 * 6 * 1 / 60 = 10: on the band's edge, conditional.
    assert result.grr_percent_tolerance == 10.0
    assert result.verdict == "conditional"
    assert result.grr_percent_tv == pytest.approx(100 / math.sqrt(26), abs=1e-12)
    assert result.ndc == 7  # floor(1.41 * 5 / 1) = floor(7.05)
    assert gauge_rr(HAND_TABLE, 61.0).verdict == "acceptable"  # 9.84 %
    assert gauge_rr(HAND_TABLE, 20.0).verdict == "conditional"  # 30 %: still conditional
    assert gauge_rr(HAND_TABLE, 19.9).verdict == "unacceptable"  # 30.15 %


def test_grr_with_no_part_variation_has_pv_0_and_ndc_0() -> None:
    # Part means 2 and 2, spread +-1: MS_parts = 0 < MS_within = 2, PV clipped at 0.
    result = gauge_rr([[1, 3], [1, 3]], 100.0)
    assert result.ms_parts_mm2 == 0.0 and result.ms_within_mm2 == 2.0
    assert result.pv_mm == 0.0 and result.ndc == 0
    assert result.tv_mm == result.grr_mm == math.sqrt(2)
    assert result.grr_percent_tv == pytest.approx(100.0, abs=1e-12)


@pytest.mark.parametrize(
    ("percent", "expected"),
    [
        (0.0, "acceptable"),
        (9.999999, "acceptable"),
        (10.0, "conditional"),
        (30.0, "conditional"),
        (30.000001, "unacceptable"),
    ],
)
def test_verdict_bands(percent: float, expected: str) -> None:
    assert verdict(percent) == expected


def _anova(table: np.ndarray) -> tuple[float, float, float, float]:
    """MS_parts, MS_within, F, p of a one-way ANOVA by statsmodels (OLS on part dummies)."""
    p, r = table.shape
    frame = pd.DataFrame({"y": table.ravel(), "part": np.repeat([f"p{i}" for i in range(p)], r)})
    anova = sm.stats.anova_lm(ols("y ~ C(part)", data=frame).fit(), typ=1)
    ms = anova["sum_sq"] / anova["df"]
    assert anova.loc["C(part)", "df"] == p - 1 and anova.loc["Residual", "df"] == p * (r - 1)
    return (
        float(ms["C(part)"]),
        float(ms["Residual"]),
        float(anova.loc["C(part)", "F"]),
        float(anova.loc["C(part)", "PR(>F)"]),
    )


@pytest.mark.parametrize(
    ("seed", "parts", "repeats", "part_sd", "repeat_sd"),
    [
        (1, 10, 3, 0.05, 0.005),
        (2, 5, 2, 0.01, 0.01),
        (3, 20, 5, 0.002, 0.004),
        (4, 2, 10, 0.3, 0.1),
    ],
)
def test_grr_against_statsmodels_anova_on_seeded_data(
    seed: int, parts: int, repeats: int, part_sd: float, repeat_sd: float
) -> None:
    rng = np.random.default_rng(seed)
    true_parts = 25.0 + part_sd * rng.standard_normal(parts)
    table = true_parts[:, None] + repeat_sd * rng.standard_normal((parts, repeats))
    tolerance = 0.4
    ms_parts, ms_within, f_ratio, _ = _anova(table)
    assert f_ratio == pytest.approx(stats.f_oneway(*table).statistic, rel=1e-9)
    ev = math.sqrt(ms_within)
    pv = math.sqrt(max(0.0, (ms_parts - ms_within) / repeats))
    tv = math.hypot(ev, pv)
    result = gauge_rr(table.tolist(), tolerance)
    assert result.ms_parts_mm2 == pytest.approx(ms_parts, rel=1e-9)
    assert result.ms_within_mm2 == pytest.approx(ms_within, rel=1e-9)
    assert result.ev_mm == result.grr_mm == pytest.approx(ev, rel=1e-9)
    assert result.pv_mm == pytest.approx(pv, rel=1e-9, abs=1e-15)
    assert result.tv_mm == pytest.approx(tv, rel=1e-9)
    assert result.grr_percent_tolerance == pytest.approx(100 * 6 * ev / tolerance, rel=1e-9)
    assert result.grr_percent_tv == pytest.approx(100 * ev / tv, rel=1e-9)
    assert result.ndc == math.floor(1.41 * pv / ev)
    assert result.verdict == verdict(100 * 6 * ev / tolerance)


def test_grr_seeded_cases_span_the_verdicts() -> None:
    """The seeded tables above are not all one verdict (so the comparison sees each)."""
    seen = set()
    for seed, parts, repeats, part_sd, repeat_sd in [
        (1, 10, 3, 0.05, 0.005),
        (2, 5, 2, 0.01, 0.01),
        (4, 2, 10, 0.3, 0.1),
    ]:
        rng = np.random.default_rng(seed)
        true_parts = 25.0 + part_sd * rng.standard_normal(parts)
        table = true_parts[:, None] + repeat_sd * rng.standard_normal((parts, repeats))
        seen.add(gauge_rr(table, 0.4).verdict)
    assert seen == {"acceptable", "conditional", "unacceptable"}


# --- refusals ---------------------------------------------------------------------


def _refused(call: Any, field: str, message: str) -> None:
    with pytest.raises(InputError, match=message) as info:
        call()
    assert info.value.field == field


def test_type1_refusals() -> None:
    good = _type1_values(0.0)
    _refused(lambda: type1_study(good[:24], 100.0, 40.0), "values_mm", "at least 25")
    _refused(lambda: type1_study([*good[:3], math.nan, *good[4:]], 100, 40), "values_mm[3]", "NaN")
    _refused(lambda: type1_study([*good[:-1], math.inf], 100, 40), "values_mm[24]", "infinite")
    _refused(lambda: type1_study([*good[:-1], "1"], 100, 40), "values_mm[24]", "number")
    _refused(lambda: type1_study([*good[:-1], True], 100, 40), "values_mm[24]", "number")
    _refused(lambda: type1_study({"a": 1}, 100, 40), "values_mm", "list")  # type: ignore[arg-type]
    _refused(lambda: type1_study(good, math.nan, 40), "reference_mm", "NaN")
    _refused(lambda: type1_study(good, None, 40), "reference_mm", "number")  # type: ignore[arg-type]
    for T in (0.0, -1.0):
        _refused(lambda T=T: type1_study(good, 100, T), "tolerance_mm", "positive")
    _refused(lambda: type1_study(good, 100, math.inf), "tolerance_mm", "infinite")
    _refused(lambda: type1_study([0.1] * 30, 0.1, 1.0), "values_mm", r"do not vary \(s = 0\)")


def test_grr_refusals() -> None:
    _refused(lambda: gauge_rr([[1, 2, 3]], 1.0), "values_mm", "at least 2 parts")
    _refused(lambda: gauge_rr([], 1.0), "values_mm", "at least 2 parts")
    _refused(lambda: gauge_rr([[1], [2]], 1.0), "values_mm[0]", "at least 2")
    _refused(lambda: gauge_rr([[1, 2], [2, 3, 4]], 1.0), "values_mm[1]", "balanced")
    _refused(lambda: gauge_rr([[1, 2], 3], 1.0), "values_mm[1]", "list")
    _refused(lambda: gauge_rr([[1, 2], [2, math.nan]], 1.0), "values_mm[1][1]", "NaN")
    _refused(lambda: gauge_rr([[1, 2], [2, None]], 1.0), "values_mm[1][1]", "number")
    _refused(lambda: gauge_rr("table", 1.0), "values_mm", "list")  # type: ignore[arg-type]
    for T in (0, -0.5):
        _refused(lambda T=T: gauge_rr(HAND_TABLE, T), "tolerance_mm", "positive")
    # Repeats equal on every part: EV = GRR = 0, refused (ndc would be unbounded).
    _refused(lambda: gauge_rr([[1, 1], [2, 2], [3, 3]], 1.0), "values_mm", r"EV = GRR = 0")


# --- through the contract -----------------------------------------------------------


def test_contract_answers_type1_and_grr() -> None:
    body = {
        "study": "type1",
        "values_mm": _type1_values(0.0),
        "reference_mm": 100,
        "tolerance_mm": 40,
    }
    answer = solve("msa", body)
    json.dumps(answer, allow_nan=False)
    assert {"n", "mean_mm", "bias_mm", "std_mm", "cg", "cgk", "capable"} <= set(answer)
    assert answer["capable"] is True and answer["n"] == 25
    answer = solve("msa", {"study": "grr", "values_mm": HAND_TABLE, "tolerance_mm": 60})
    json.dumps(answer, allow_nan=False)
    assert {
        k: answer[k] for k in ("parts", "repeats", "ev_mm", "pv_mm", "grr_mm", "ndc", "verdict")
    } == {
        "parts": 4,
        "repeats": 3,
        "ev_mm": 1.0,
        "pv_mm": 5.0,
        "grr_mm": 1.0,
        "ndc": 7,
        "verdict": "conditional",
    }
    assert set(answer) >= {"tv_mm", "grr_percent_tolerance", "grr_percent_tv"}


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({}, "study"),
        ({"study": "type2"}, "study"),
        ({"study": "grr", "tolerance_mm": 1}, "values_mm"),
        ({"study": "grr", "values_mm": HAND_TABLE}, "tolerance_mm"),
        ({"study": "type1", "values_mm": [1.0] * 25, "tolerance_mm": 1}, "reference_mm"),
        ({"study": "grr", "values_mm": [[1, 2], [3, 4e9]], "tolerance_mm": 1}, "values_mm[1][1]"),
    ],
)
def test_contract_refusals_name_the_field(body: dict[str, Any], field: str) -> None:
    with pytest.raises(InputError) as info:
        solve("msa", body)
    assert info.value.field == field
