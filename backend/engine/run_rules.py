"""Run rules of a control chart: the Western Electric rules and Nelson's eight.

A Shewhart chart's 3-sigma limit alone misses a small sustained shift or a trend; the run
rules read the pattern of the points against the centre line and the 1-, 2- and 3-sigma
zones (Western Electric Co., *Statistical Quality Control Handbook*, 1956, the zone tests;
L. S. Nelson, "The Shewhart Control Chart - Tests for Special Causes", *Journal of Quality
Technology* 16(4), 1984; Montgomery, *Introduction to Statistical Quality Control*, 7th ed.,
section 5.3.6). With ``z_t = (x_t - centre) / sigma``:

=====  =================================================================  ============
rule   fires at point t when                                              also
=====  =================================================================  ============
N1     ``|z_t| > 3`` (one point beyond a 3-sigma limit)                   WE1
N2     9 points in a row on one side of the centre line
N3     6 points in a row steadily increasing or steadily decreasing
N4     14 points in a row alternating up and down
N5     2 of 3 points in a row beyond 2 sigma on the same side             WE2
N6     4 of 5 points in a row beyond 1 sigma on the same side             WE3
N7     15 points in a row within 1 sigma of the centre line (either side)
N8     8 points in a row beyond 1 sigma (either side, none within it)
WE4    8 points in a row on one side of the centre line
=====  =================================================================  ============

A point exactly on the centre line breaks a one-side run; two equal points break a trend
and an alternation. Each rule fires at the last point of the run that completes it, and
at every later point while the run goes on; :func:`alarms` groups those points into one
alarm per run. The individuals chart's sigma is the moving-range one, ``MR / d2`` with
``d2 = 1.128`` (the chart's ``centre +/- 3 sigma`` limits); the rules take it as given.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray

#: The rule sets a station can choose, each in its conventional order.
WESTERN_ELECTRIC = ("WE1", "WE2", "WE3", "WE4")
NELSON = ("N1", "N2", "N3", "N4", "N5", "N6", "N7", "N8")
RULES = (*NELSON, "WE1", "WE2", "WE3", "WE4")

#: What each rule tests, for the chart's legend and the alarm list.
DESCRIPTIONS = {
    "N1": "1 point beyond 3 sigma",
    "N2": "9 points in a row on one side of the centre line",
    "N3": "6 points in a row steadily increasing or decreasing",
    "N4": "14 points in a row alternating up and down",
    "N5": "2 of 3 points beyond 2 sigma on the same side",
    "N6": "4 of 5 points beyond 1 sigma on the same side",
    "N7": "15 points in a row within 1 sigma",
    "N8": "8 points in a row beyond 1 sigma, either side",
    "WE1": "1 point beyond 3 sigma",
    "WE2": "2 of 3 points beyond 2 sigma on the same side",
    "WE3": "4 of 5 points beyond 1 sigma on the same side",
    "WE4": "8 points in a row on one side of the centre line",
}


#: How many points the run that completes each rule spans.
SPANS = {
    "N1": 1, "N2": 9, "N3": 6, "N4": 14, "N5": 3, "N6": 5, "N7": 15, "N8": 8,
    "WE1": 1, "WE2": 3, "WE3": 5, "WE4": 8,
}  # fmt: skip


@dataclass(frozen=True)
class Alarm:
    """One run that broke a rule: points ``first`` to ``last`` (indices into the series,
    ``first`` where the run that completed the rule began)."""

    rule: str
    first: int
    last: int


def _run_length(condition: np.ndarray) -> np.ndarray:
    """Per index, how many consecutive ``True`` end there (0 where it is ``False``)."""
    out = np.zeros(len(condition), dtype=int)
    run = 0
    for i, c in enumerate(condition):
        run = run + 1 if c else 0
        out[i] = run
    return out


def _in_window(condition: np.ndarray, n: int) -> np.ndarray:
    """Per index, how many of the last ``n`` points (fewer at the start) meet ``condition``."""
    total = np.concatenate([[0], np.cumsum(condition.astype(int))])
    i = np.arange(1, len(condition) + 1)
    return total[i] - total[np.maximum(i - n, 0)]


def _fires(rule: str, z: np.ndarray) -> np.ndarray:
    """Where ``rule`` fires (:data:`SPANS` says how far back its completing run starts)."""
    step = np.diff(z)
    up = np.concatenate([[False], step > 0])
    down = np.concatenate([[False], step < 0])
    if rule in ("N1", "WE1"):
        return np.abs(z) > 3.0
    if rule in ("N2", "WE4"):
        n = SPANS[rule]
        return (_run_length(z > 0) >= n) | (_run_length(z < 0) >= n)
    if rule == "N3":
        return (_run_length(up) >= 5) | (_run_length(down) >= 5)
    if rule == "N4":
        turns = np.zeros(len(z), dtype=bool)
        turns[2:] = step[1:] * step[:-1] < 0
        return _run_length(turns) >= 12
    if rule in ("N5", "WE2"):
        return (_in_window(z > 2, 3) >= 2) | (_in_window(z < -2, 3) >= 2)
    if rule in ("N6", "WE3"):
        return (_in_window(z > 1, 5) >= 4) | (_in_window(z < -1, 5) >= 4)
    if rule == "N7":
        return _run_length(np.abs(z) < 1) >= 15
    return _run_length(np.abs(z) > 1) >= 8


def rule_points(
    values: Sequence[float] | FloatArray, centre: float, sigma: float, rules: Sequence[str]
) -> dict[str, list[int]]:
    """Per rule of ``rules``, the indices of ``values`` at which it fires."""
    x = np.asarray(values, dtype=float)
    if x.ndim != 1 or not np.all(np.isfinite(x)):
        raise InputError("the series is a list of finite numbers", "values")
    if not (np.isfinite(centre) and np.isfinite(sigma) and sigma > 0):
        raise InputError(f"sigma must be a finite number > 0, got {sigma!r}", "sigma")
    unknown = [r for r in rules if r not in SPANS]
    if unknown:
        raise InputError(f"no run rule {unknown[0]!r}; the rules are {list(RULES)}", "rules")
    z = (x - centre) / sigma
    return {rule: np.flatnonzero(_fires(rule, z)).tolist() for rule in rules}


def alarms(
    values: Sequence[float] | FloatArray, centre: float, sigma: float, rules: Sequence[str]
) -> list[Alarm]:
    """The series' alarms: per rule, one per run of consecutive points at which it fires,
    from the start of the run that completed it; in order of their first point."""
    x = np.asarray(values, dtype=float)
    found: list[Alarm] = []
    for rule, points in rule_points(x, centre, sigma, rules).items():
        span = SPANS[rule]
        start = prev = None
        for i in [*points, None]:
            if i is not None and prev is not None and i == prev + 1:
                prev = i
                continue
            if start is not None and prev is not None:
                found.append(Alarm(rule, max(0, start - span + 1), prev))
            start = prev = i
    return sorted(found, key=lambda a: (a.first, RULES.index(a.rule)))
