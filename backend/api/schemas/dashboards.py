"""Answers of the ``/dashboards`` routes: the quality engineer's statistics over a time
window, and the views the dashboard page builds on (its context, the window of its
filters, products, overview, individuals chart, one vector against the CMM)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel

from backend.api.schemas.common import UtcTime
from backend.services.dashboard_views import CPK_CAPABLE, CPK_MINIMUM

# --- per point statistics, correlation and trend -----------------------------------------


class AxisStatistics(BaseModel):
    axis: str
    mean_deviation_mm: float | None
    std_mm: float | None
    min_mm: float | None
    max_mm: float | None
    tolerance_mm: float
    cp: float | None
    cpk: float | None
    #: A vector the 3-2-1 frame fixes (it does not vary): a datum, no Cp/Cpk.
    datum: bool = False


class PointStatistics(BaseModel):
    point: str
    n: int
    nok: int
    axes: list[AxisStatistics]


class PointsPublic(BaseModel):
    data: list[PointStatistics]
    count: int


class VectorCorrelation(BaseModel):
    point: str
    axis: str
    n: int
    mean_deviation_mm: float
    correlation: float | None
    lilliefors_n: int
    lilliefors_d: float | None
    lilliefors_p: float | None


class Bin(BaseModel):
    count: int
    rate: float
    range_mm: list[float | None] | None = None
    range: list[float | None] | None = None


class CorrelationPublic(BaseModel):
    products: int
    per_vector: list[VectorCorrelation]
    deviation_bins: list[Bin]
    correlation_bins: list[Bin]


class TrendBucket(BaseModel):
    start: str
    n: int
    nok: int
    mean_deviation_mm: list[float]


class TrendPublic(BaseModel):
    point: str
    bucket: str
    data: list[TrendBucket]


# --- sign-in and context ---------------------------------------------------------------


class SignedIn(BaseModel):
    name: str
    role: str


class ContextPoint(BaseModel):
    name: str
    sensor: str
    nominal_mm: tuple[float, float, float]
    tolerance_mm: tuple[float, float, float]
    rps_role: str | None


class ContextCalibration(BaseModel):
    id: int
    sensor: str
    #: ``robot`` (a robot calibration: the robot model and the hand-eye), ``flexible`` (a
    #: hand-eye), ``stationary``; the filter's label says which.
    kind: str
    created_at: UtcTime
    active: bool


class ContextOffsetSet(BaseModel):
    id: int
    created_at: UtcTime
    note: str
    products: int
    active: bool


class Panel(BaseModel):
    name: str
    #: Closed polygon of the panel in the work frame's x-y plane, mm.
    outline_mm: list[tuple[float, float]]


class ContextPublic(BaseModel):
    station: str
    points: list[ContextPoint]
    calibrations: list[ContextCalibration]
    offset_sets: list[ContextOffsetSet]
    products: int
    first_measured_at: UtcTime | None
    last_measured_at: UtcTime | None
    panel: Panel
    #: Cpk bands the page colours by: at least ``cpk_capable`` is capable, below
    #: ``cpk_minimum`` is out of band, between is to watch.
    cpk_capable: float = CPK_CAPABLE
    cpk_minimum: float = CPK_MINIMUM


# --- window, products and overview -------------------------------------------------------


class WindowPublic(BaseModel):
    start: UtcTime | None
    end: UtcTime | None
    #: Products in ``[start, end)``; 0 when the filters match none (``empty``).
    products: int
    #: Of those, products measured with another calibration or offset set than chosen.
    other: int
    empty: bool


class ProductRow(BaseModel):
    id: int
    serial: str
    cycle: int
    measured_at: UtcTime
    ok: bool
    nok_points: int
    offset_set_id: int | None
    cmm: bool


class ProductsPublic(BaseModel):
    data: list[ProductRow]
    #: Products in the window (``data`` holds at most ``limit`` of them, newest first).
    count: int


class ActiveCalibration(BaseModel):
    sensor: str
    id: int | None
    created_at: UtcTime | None
    age_days: float | None
    too_old: bool


class ActiveOffset(BaseModel):
    id: int
    created_at: UtcTime
    note: str
    products: int


class Warning(BaseModel):
    kind: Literal["calibration_missing", "calibration_age", "drift", "drift_check", "drift_alarm"]
    message: str
    drift_check_id: int | None = None
    sensor: str | None = None
    point: str | None = None
    axis: str | None = None


class OverviewPublic(BaseModel):
    products: int
    ok: int
    nok: int
    ok_rate: float | None
    latest: list[ProductRow]
    calibrations: list[ActiveCalibration]
    offset_set: ActiveOffset | None
    warnings: list[Warning]
    max_calibration_age_days: float
    recent: int


# --- individuals chart and one vector against the CMM -------------------------------------


class IndividualsPublic(BaseModel):
    point: str
    axis: str
    #: Products in the window.
    n: int
    tolerance_mm: float
    #: Centre line and limits, over the products drawn.
    centre_mm: float | None
    moving_range_mm: float | None
    ucl_mm: float | None
    lcl_mm: float | None
    #: The moving-range chart's upper limit (D4 MR, its lower limit 0).
    mr_ucl_mm: float | None
    #: A vector the 3-2-1 frame fixes (it does not vary): a datum, not charted for capability.
    datum: bool
    #: The station's run rules, and the index (into the series below) of each point at
    #: which one fires (rules that fire nowhere are left out).
    rules: list[str]
    rule_points: dict[str, list[int]]
    #: The latest ``limit`` products of the window, oldest first, column by column.
    serials: list[str]
    measured_at: list[UtcTime]
    deviation_mm: list[float]
    ok: list[bool]
    truncated: bool


class VectorPublic(BaseModel):
    point: str
    axis: str
    n: int
    #: The products with a CMM result, oldest first, column by column: compensated hybrid
    #: and CMM values relative to the nominal (mm); a deviation is ``hybrid - cmm``.
    serials: list[str]
    hybrid_mm: list[float]
    cmm_mm: list[float]
    correlation: float | None
    slope: float | None
    intercept_mm: float | None
    mean_deviation_mm: float | None
    std_deviation_mm: float | None
    lilliefors_d: float | None
    lilliefors_p: float | None


# --- change points -----------------------------------------------------------------------


class ProductRef(BaseModel):
    id: int
    serial: str
    measured_at: UtcTime


class SensorChangePublic(BaseModel):
    sensor: str
    kind: str
    status: Literal["in control", "changed", "not enough products"]
    calibration_id: int | None
    products: int
    first: ProductRef | None
    changed_from: ProductRef | None
    alarm_at: ProductRef | None
    axis: Literal["x", "y", "z"] | None
    shift_mm: list[float] | None
    series_start: int
    upper: list[list[float]]
    lower: list[list[float]]


class ChangePointLimits(BaseModel):
    k: float
    h: float
    reference_products: int
    lag_products: int
    arl0_products: float


class ChangePointsPublic(BaseModel):
    station: str
    sensors: list[SensorChangePublic]
    changed: list[str]
    limits: ChangePointLimits


class SpcAlarmPublic(BaseModel):
    point: str
    axis: str
    #: The run rule (``N1``-``N8``, ``WE1``-``WE4``) and what it tests.
    rule: str
    description: str
    #: The run that broke it: its first and last product.
    first_serial: str
    last_serial: str
    first_measured_at: UtcTime
    last_measured_at: UtcTime
    points: int
    #: The chart it was read on: centre line and moving-range sigma, mm.
    centre_mm: float
    sigma_mm: float


class DatumPublic(BaseModel):
    point: str
    axis: str


class SpcAlarmsPublic(BaseModel):
    station: str
    #: The run rules applied (the station YAML's ``spc.rules``).
    rules: list[str]
    #: Products read: the latest ``window_products`` of the range, and how many there were.
    window_products: int
    products: int
    #: Newest first (by the run's last product).
    alarms: list[SpcAlarmPublic]
    #: Vectors fixed by the 3-2-1 frame, left out.
    datums: list[DatumPublic]


class TimelineEventPublic(BaseModel):
    at: UtcTime
    #: ``calibration`` (a sensor's), ``robot`` (the robot layer) or ``offset_set``.
    subject: str
    #: ``activate``, ``rollback``; the robot layer also ``nominal``.
    action: str
    #: The calibration, robot model or offset set put in force (``None``: the nominal
    #: robot), and the one it replaced.
    activated_id: int | None
    previous_id: int | None
    who: str
    why: str
    #: The sensor of a calibration event.
    sensor: str | None
    #: A calibration's kind (``flexible``, ``robot``, ``stationary``...), a robot model's
    #: source (``identified``, ``drift``).
    kind: str | None
    #: A short text for a chart.
    label: str


class TimelinePublic(BaseModel):
    station: str
    #: Oldest first; at most 1,000 (the newest of the range), ``truncated`` if more.
    events: list[TimelineEventPublic]
    truncated: bool
