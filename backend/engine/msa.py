"""Measurement system analysis of a gauge (AIAG, *Measurement Systems Analysis*, 4th ed.).

The station is an automated gauge: before its numbers are trusted (PPAP), a plant runs

- a **Type-1 study**: one master part of known reference value measured n >= 25 times.
  With ``s`` the sample standard deviation (n - 1) and ``T`` the whole tolerance width
  (USL - LSL), the usual 20 % of tolerance against a 6 s spread::

      bias = mean - reference
      Cg   = 0.2 T / (6 s)
      Cgk  = (0.1 T - |bias|) / (3 s)
      capable  <=>  Cg >= 1.33 and Cgk >= 1.33

- a **gauge R&R of an automated gauge** (no operator factor, the AIAG ANOVA method with
  the operator term absent): p >= 2 parts each measured r >= 2 times, balanced, analysed
  by one-way ANOVA with the part as the factor::

      MS_parts  = r * sum_i (mean_i - mean)^2 / (p - 1)
      MS_within = sum_ij (x_ij - mean_i)^2 / (p (r - 1))
      EV  = sqrt(MS_within)                              (repeatability)
      PV  = sqrt(max(0, (MS_parts - MS_within) / r))     (part variation)
      GRR = EV,   TV = sqrt(GRR^2 + PV^2)
      %GRR of tolerance = 100 * 6 GRR / T,   %GRR of TV = 100 * GRR / TV
      ndc = floor(1.41 * PV / GRR)

  The verdict is AIAG's by the %GRR of tolerance: under 10 acceptable, 10 to 30
  (both included) conditional, over 30 unacceptable; AIAG also asks ndc >= 5.

Degenerate studies are refused, not answered with an infinity (the contract never answers
one): a Type-1 series that does not vary (s = 0) has no Cg or Cgk, and an R&R table whose
repeats agree exactly on every part (EV = GRR = 0) has no ndc (1.41 PV / 0). Both mean
the gauge's resolution is too coarse to show its own repeatability, which AIAG requires
before a study counts. "Does not vary" is a spread within 1e-12 of the values' size, the
engine's rounding rule (``accuracy.pearson_r``).

Every refusal is an :class:`InputError` naming the contract field
(``../shared/CONTRACT.md``, ``hvi solve msa``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray

#: The fewest repeats of a Type-1 study (AIAG / VDA 5 ask 25 at least, 50 usual).
MIN_TYPE1_VALUES = 25
#: The fewest parts and repeats per part of a gauge R&R.
MIN_PARTS = 2
MIN_REPEATS = 2
#: Cg and Cgk at or above this: capable.
CAPABLE_CG = 1.33
#: %GRR of tolerance: below the first acceptable, up to the second conditional.
GRR_ACCEPTABLE_BELOW = 10.0
GRR_CONDITIONAL_UP_TO = 30.0
#: AIAG's least number of distinct categories.
MIN_NDC = 5
#: A spread below this fraction of the values' size is rounding, not variation.
ROUNDING = 1e-12

Verdict = Literal["acceptable", "conditional", "unacceptable"]


@dataclass(frozen=True)
class Type1Result:
    """A Type-1 study (module docstring): sample statistics and Cg, Cgk."""

    n: int
    mean_mm: float
    bias_mm: float
    std_mm: float
    cg: float
    cgk: float
    capable: bool
    reference_mm: float
    tolerance_mm: float

    def as_contract(self) -> dict[str, Any]:
        """The contract's Type-1 answer (with ``study``, ``reference_mm`` and
        ``tolerance_mm`` added)."""
        return {
            "study": "type1",
            "n": self.n,
            "mean_mm": self.mean_mm,
            "bias_mm": self.bias_mm,
            "std_mm": self.std_mm,
            "cg": self.cg,
            "cgk": self.cgk,
            "capable": self.capable,
            "reference_mm": self.reference_mm,
            "tolerance_mm": self.tolerance_mm,
        }


@dataclass(frozen=True)
class GaugeRRResult:
    """A gauge R&R by one-way ANOVA (module docstring)."""

    parts: int
    repeats: int
    ev_mm: float
    pv_mm: float
    grr_mm: float
    tv_mm: float
    grr_percent_tolerance: float
    grr_percent_tv: float
    ndc: int
    verdict: Verdict
    ms_parts_mm2: float
    ms_within_mm2: float
    tolerance_mm: float

    def as_contract(self) -> dict[str, Any]:
        """The contract's R&R answer (with ``study``, the two mean squares, their degrees
        of freedom and ``tolerance_mm`` added)."""
        return {
            "study": "grr",
            "parts": self.parts,
            "repeats": self.repeats,
            "ev_mm": self.ev_mm,
            "pv_mm": self.pv_mm,
            "grr_mm": self.grr_mm,
            "tv_mm": self.tv_mm,
            "grr_percent_tolerance": self.grr_percent_tolerance,
            "grr_percent_tv": self.grr_percent_tv,
            "ndc": self.ndc,
            "verdict": self.verdict,
            "ms_parts_mm2": self.ms_parts_mm2,
            "ms_within_mm2": self.ms_within_mm2,
            "df_parts": self.parts - 1,
            "df_within": self.parts * (self.repeats - 1),
            "tolerance_mm": self.tolerance_mm,
        }


def _number(value: Any, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError("expected a number", field)
    number = float(value)
    if not math.isfinite(number):
        raise InputError("NaN or infinite value", field)
    return number


def check_tolerance(tolerance_mm: Any, field: str = "tolerance_mm") -> float:
    """The whole tolerance width T (USL - LSL): a positive finite number of mm."""
    T = _number(tolerance_mm, field)
    if T <= 0:
        raise InputError("the tolerance is the whole width USL - LSL: it must be positive", field)
    return T


def _values(values: Any, field: str) -> FloatArray:
    """A 1-D list of finite numbers; the first bad one is named (``values_mm[7]``)."""
    if isinstance(values, np.ndarray):
        values = values.tolist()
    if not isinstance(values, (list, tuple)):
        raise InputError("expected a list of numbers", field)
    return np.array([_number(v, f"{field}[{i}]") for i, v in enumerate(values)], dtype=float)


def _varies(spread: float, values: FloatArray) -> bool:
    """Whether a spread (mm) is variation, not rounding of values of this size."""
    return spread > ROUNDING * (float(np.max(np.abs(values))) + 1.0)


def verdict(grr_percent_tolerance: float) -> Verdict:
    """AIAG's verdict by %GRR of tolerance: < 10, 10-30 (both included), > 30."""
    if grr_percent_tolerance < GRR_ACCEPTABLE_BELOW:
        return "acceptable"
    if grr_percent_tolerance <= GRR_CONDITIONAL_UP_TO:
        return "conditional"
    return "unacceptable"


def type1_study(
    values_mm: Sequence[float] | FloatArray,
    reference_mm: float,
    tolerance_mm: float,
    field: str = "values_mm",
) -> Type1Result:
    """The Type-1 study of one master part measured n >= 25 times.

    Parameters
    ----------
    values_mm : sequence of float, length n >= 25
        The repeated measurements of the master part.
    reference_mm : float
        Its reference value (from a better gauge, e.g. the CMM).
    tolerance_mm : float
        The whole tolerance width T = USL - LSL, > 0.
    field : str
        The name of ``values_mm`` in refusals (the contract's field).

    Raises
    ------
    InputError
        Non-numbers or non-finite values (naming the index), fewer than 25 values,
        ``tolerance_mm <= 0``, values that do not vary (s = 0: no Cg).
    """
    x = _values(values_mm, field)
    reference = _number(reference_mm, "reference_mm")
    T = check_tolerance(tolerance_mm)
    n = len(x)
    if n < MIN_TYPE1_VALUES:
        raise InputError(
            f"{n} values: a Type-1 study needs at least {MIN_TYPE1_VALUES} repeats of the "
            "master part",
            field,
        )
    mean = float(np.mean(x))
    s = float(np.std(x, ddof=1))
    if not _varies(s, x):
        raise InputError(
            "the values do not vary (s = 0): Cg and Cgk are unbounded; the gauge's "
            "resolution is too coarse to show its repeatability",
            field,
        )
    bias = mean - reference
    cg = 0.2 * T / (6.0 * s)
    cgk = (0.1 * T - abs(bias)) / (3.0 * s)
    return Type1Result(
        n=n,
        mean_mm=mean,
        bias_mm=bias,
        std_mm=s,
        cg=cg,
        cgk=cgk,
        capable=bool(cg >= CAPABLE_CG and cgk >= CAPABLE_CG),
        reference_mm=reference,
        tolerance_mm=T,
    )


def _table(values: Any, field: str) -> FloatArray:
    """A balanced p x r table of finite numbers; the first bad cell or row is named."""
    if isinstance(values, np.ndarray):
        values = values.tolist()
    if not isinstance(values, (list, tuple)):
        raise InputError("expected a list of parts, each a list of repeats", field)
    if len(values) < MIN_PARTS:
        raise InputError(
            f"{len(values)} part(s): a gauge R&R needs at least {MIN_PARTS} parts", field
        )
    rows = [_values(row, f"{field}[{i}]") for i, row in enumerate(values)]
    r = len(rows[0])
    for i, row in enumerate(rows):
        if len(row) != r:
            raise InputError(
                f"part {i} has {len(row)} repeats, part 0 has {r}: the study must be "
                "balanced (every part measured the same number of times)",
                f"{field}[{i}]",
            )
    if r < MIN_REPEATS:
        raise InputError(
            f"{r} repeat(s) per part: a gauge R&R needs at least {MIN_REPEATS}", f"{field}[0]"
        )
    return np.array(rows, dtype=float)


def gauge_rr(
    values_mm: Sequence[Sequence[float]] | FloatArray,
    tolerance_mm: float,
    field: str = "values_mm",
) -> GaugeRRResult:
    """The gauge R&R of an automated gauge by one-way ANOVA (module docstring).

    Parameters
    ----------
    values_mm : p x r table (one row per part, one column per repeat)
        p >= 2 parts, each measured r >= 2 times.
    tolerance_mm : float
        The whole tolerance width T = USL - LSL, > 0.
    field : str
        The name of ``values_mm`` in refusals.

    Raises
    ------
    InputError
        Non-numbers or non-finite values (naming the cell), fewer than 2 parts or 2
        repeats, a ragged table (naming the row), ``tolerance_mm <= 0``, repeats that
        agree exactly on every part (EV = GRR = 0: no ndc).
    """
    x = _table(values_mm, field)
    T = check_tolerance(tolerance_mm)
    p, r = x.shape
    part_means = x.mean(axis=1)
    grand = float(part_means.mean())
    ms_parts = float(r * np.sum((part_means - grand) ** 2) / (p - 1))
    ms_within = float(np.sum((x - part_means[:, None]) ** 2) / (p * (r - 1)))
    ev = math.sqrt(ms_within)
    if not _varies(ev, x):
        raise InputError(
            "the repeats agree exactly on every part (EV = GRR = 0): ndc = 1.41 PV / GRR is "
            "unbounded; the gauge's resolution is too coarse to show its repeatability",
            field,
        )
    pv = math.sqrt(max(0.0, (ms_parts - ms_within) / r))
    grr = ev
    tv = math.sqrt(grr**2 + pv**2)
    percent_tolerance = 100 * 6 * grr / T
    return GaugeRRResult(
        parts=p,
        repeats=r,
        ev_mm=ev,
        pv_mm=pv,
        grr_mm=grr,
        tv_mm=tv,
        grr_percent_tolerance=percent_tolerance,
        grr_percent_tv=100 * grr / tv,
        ndc=math.floor(1.41 * pv / grr),
        verdict=verdict(percent_tolerance),
        ms_parts_mm2=ms_parts,
        ms_within_mm2=ms_within,
        tolerance_mm=T,
    )
