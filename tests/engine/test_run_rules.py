"""The run rules on series made to fire each rule at a known point and on near misses that
must not; a run is one alarm; bad input is refused naming the field."""

from __future__ import annotations

import numpy as np
import pytest

from backend.engine.errors import InputError
from backend.engine.run_rules import NELSON, RULES, WESTERN_ELECTRIC, Alarm, alarms, rule_points

# Series in sigma units about a centre of 10 mm with sigma 0.02 mm.
CENTRE, SIGMA = 10.0, 0.02


def _fired(rule: str, z: list[float]) -> list[int]:
    values = CENTRE + SIGMA * np.asarray(z)
    return rule_points(values, CENTRE, SIGMA, [rule])[rule]


ALTERNATING = [0.5 * (-1) ** k for k in range(20)]


@pytest.mark.parametrize(
    ("rule", "z", "fires_at"),
    [
        ("N1", [0.5, -0.5, 3.2, 0.1], [2]),
        ("N1", [0.5, -0.5, -3.2, 0.1], [2]),
        ("N1", [0.5, -0.5, 2.9, 0.1], []),
        ("WE1", [0.5, -3.01], [1]),
        ("N2", [0.5] * 9, [8]),
        ("N2", [0.5] * 8, []),
        ("N2", [-0.5] * 4 + [0.0] + [-0.5] * 5, []),  # a point on the centre line breaks it
        ("WE4", [0.5] * 8, [7]),
        ("WE4", [-0.5] * 7, []),
        ("N3", [0.1 * k for k in range(6)], [5]),
        ("N3", [-0.1 * k for k in range(6)], [5]),
        ("N3", [0.1 * k for k in range(5)], []),
        ("N3", [0.0, 0.1, 0.2, 0.2, 0.3, 0.4], []),  # two equal points break the trend
        ("N4", ALTERNATING[:14], [13]),
        ("N4", ALTERNATING[:13], []),
        ("N5", [0.0, 2.5, 0.0, 2.5], [3]),
        ("WE2", [0.0, -2.5, -2.1], [2]),
        ("N5", [2.5, 0.0, -2.5], []),  # beyond 2 sigma, but on both sides
        ("N6", [1.5, 1.5, 0.0, 1.5, 1.5], [4]),
        ("WE3", [-1.5, -1.5, -1.5, -1.5], [3]),
        ("N6", [1.5, 1.5, 0.0, -1.5, 1.5], []),
        ("N7", ALTERNATING[:15], [14]),
        ("N7", ALTERNATING[:14], []),
        ("N8", [1.5 * (-1) ** k for k in range(8)], [7]),
        ("N8", [1.5, -1.5, 1.5, -1.5, 0.5, 1.5, -1.5, 1.5], []),
    ],
)
def test_each_rule_fires_where_its_pattern_completes(
    rule: str, z: list[float], fires_at: list[int]
) -> None:
    assert _fired(rule, z) == fires_at


def test_a_run_is_one_alarm_from_where_it_began() -> None:
    z = [-1.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, -0.5]
    values = CENTRE + SIGMA * np.asarray(z)
    assert _fired("N2", z) == [9, 10, 11]
    assert alarms(values, CENTRE, SIGMA, ["N2"]) == [Alarm("N2", 1, 11)]


def test_the_rule_sets() -> None:
    assert NELSON == ("N1", "N2", "N3", "N4", "N5", "N6", "N7", "N8")
    assert WESTERN_ELECTRIC == ("WE1", "WE2", "WE3", "WE4")
    assert set(RULES) == set(NELSON) | set(WESTERN_ELECTRIC)


def test_in_control_noise_raises_the_3_sigma_rule_at_its_rate() -> None:
    """Independent normal points beyond 3 sigma: p = 0.0027 (within 4 binomial sigma)."""
    n = 20_000
    values = np.random.default_rng(7).normal(CENTRE, SIGMA, n)
    fired = len(rule_points(values, CENTRE, SIGMA, ["N1"])["N1"])
    p = 0.0027
    assert abs(fired - n * p) < 4 * np.sqrt(n * p * (1 - p))


def test_a_shift_of_one_sigma_is_caught_by_the_run_rules_not_by_the_limit() -> None:
    rng = np.random.default_rng(3)
    z = np.concatenate([rng.normal(0, 1, 50), rng.normal(1.0, 1, 50)]).clip(-2.9, 2.9)
    values = CENTRE + SIGMA * z
    found = alarms(values, CENTRE, SIGMA, NELSON)
    assert not [a for a in found if a.rule == "N1"]
    assert any(a.rule in ("N2", "N6") and a.last >= 50 for a in found)


@pytest.mark.parametrize(
    ("values", "sigma", "rules", "field"),
    [
        ([1.0, float("nan")], 1.0, ["N1"], "values"),
        ([1.0, float("inf")], 1.0, ["N1"], "values"),
        ([[1.0, 2.0]], 1.0, ["N1"], "values"),
        ([1.0, 2.0], 0.0, ["N1"], "sigma"),
        ([1.0, 2.0], float("nan"), ["N1"], "sigma"),
        ([1.0, 2.0], 1.0, ["N9"], "rules"),
    ],
)
def test_bad_input_is_refused_naming_the_field(
    values: list[float], sigma: float, rules: list[str], field: str
) -> None:
    with pytest.raises(InputError) as caught:
        rule_points(values, 0.0, sigma, rules)
    assert caught.value.field == field
