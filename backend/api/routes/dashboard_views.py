"""Read-only views the quality dashboard needs beyond ``/dashboards/{station}/points|...``.

- ``me``: the signed-in key's name and role (quality or admin keys only).
- ``context``: what the filters offer (points, calibrations, offset sets, the products'
  time span) and the panel outline for the map.
- ``window``: turns the dashboard's filters (time range, a product range by serial, a
  calibration, an offset set) into the one time window ``[start, end)`` that the
  dashboard, correlation, trend and export routes take. Products are stored in production
  order, so a run of products, and the products a calibration or an offset set was used
  for, is a time window; when a calibration or an offset set was in force in more than
  one period, the window also holds products measured otherwise, and ``other`` counts
  them.
- ``overview``: counts, OK/NOK rate, latest products, calibrations and offset set in
  force, and warnings (a calibration older than a set age; a point drifting out of its
  band: the mean deviation of the latest products beyond ``tolerance - 3 sigma`` of the
  window, where Cpk drops below 1).
- ``products``: the products of a window, newest first.
- ``individuals``: one point and axis per product (the latest ``limit`` of the window)
  with the individuals (I-MR) chart's centre ``mean`` and limits ``mean +/- 2.66 MR``
  (``3 MR / d2``, ``d2 = 1.128``), ``MR`` the mean moving range of consecutive products,
  over the products drawn.
- ``vector``: one vector's hybrid against CMM pairs (relative to nominal, mm), the
  least-squares line, Pearson r (Eq. 26), the deviations' mean and standard deviation for
  the fitted normal of the paper's Figure 6, and their Lilliefors D and p (section 4.3),
  by the engine's ``accuracy`` functions over the few thousand pairs of a window.

Every aggregate over the products is computed by the database; only the rows a chart
draws come into Python.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta
from typing import Any, Literal

import numpy as np
from fastapi import APIRouter, Query
from pydantic import BaseModel
from sqlalchemy import and_, case, exists, func, select
from sqlalchemy.orm import Session

from backend.api.deps import QualityCaller, ReaderCaller, SessionDep
from backend.api.schemas.common import Message, Name
from backend.engine.accuracy import lilliefors_pvalue, lilliefors_statistic, pearson_r
from backend.services import calibrations as calibration_service
from backend.services import dashboards as dashboard_service
from backend.services import offsets as offset_service
from backend.services.errors import InvalidError
from backend.services.stations import get_station, points_of, sensors_of
from db.models import (
    Calibration,
    CmmResult,
    FeaturePoint,
    OffsetSet,
    PointMeasurement,
    Product,
    Station,
)

router = APIRouter(prefix="/dashboards", tags=["dashboard views"])
ERRORS: dict[int | str, dict[str, Any]] = {404: {"model": Message}, 422: {"model": Message}}
AXES = ("x", "y", "z")
#: I-chart limit factor 3 / d2 for moving ranges of two (d2 = 1.128).
I_CHART_FACTOR = 3.0 / 1.128
#: Cpk bands the dashboard colours by: capable, watch, out.
CPK_CAPABLE = 1.33
CPK_MINIMUM = 1.0

Start = Query(default=None, description="From this time (inclusive, ISO 8601).")
End = Query(default=None, description="Up to this time (exclusive, ISO 8601).")
Axis = Literal["x", "y", "z"]
FirstSerial = Query(default=None, description="First product of a range (its serial).")
LastSerial = Query(default=None, description="Last product of a range (its serial).")


def _utc(moment: datetime | None) -> datetime | None:
    if moment is None:
        return None
    return moment.replace(tzinfo=UTC) if moment.tzinfo is None else moment.astimezone(UTC)


def _point(session: Session, station: Station, name: str) -> FeaturePoint:
    point = session.scalar(
        select(FeaturePoint).where(FeaturePoint.station_id == station.id, FeaturePoint.name == name)
    )
    if point is None:
        raise InvalidError(f"unknown point {name!r}", "point")
    return point


# --- sign-in ---------------------------------------------------------------------------


class SignedIn(BaseModel):
    name: str
    role: str


@router.get("/me", response_model=SignedIn, responses={401: {"model": Message}})
def me(caller: QualityCaller) -> SignedIn:
    """Who the key belongs to: the dashboard signs in only quality (and admin) keys."""
    return SignedIn(name=caller.name, role=caller.role)


# --- context ---------------------------------------------------------------------------


class ContextPoint(BaseModel):
    name: str
    sensor: str
    nominal_mm: tuple[float, float, float]
    tolerance_mm: tuple[float, float, float]
    rps_role: str | None


class ContextCalibration(BaseModel):
    id: int
    sensor: str
    created_at: datetime
    active: bool


class ContextOffsetSet(BaseModel):
    id: int
    created_at: datetime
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
    first_measured_at: datetime | None
    last_measured_at: datetime | None
    panel: Panel
    #: Cpk bands the page colours by: at least ``cpk_capable`` is capable, below
    #: ``cpk_minimum`` is out of band, between is to watch.
    cpk_capable: float = CPK_CAPABLE
    cpk_minimum: float = CPK_MINIMUM


def _panel(station: Station, points: list[FeaturePoint]) -> Panel:
    """The panel outline in the work frame's x-y plane (mm).

    The station YAML gives the panel's size, not where it lies in the work frame: it is
    drawn centred on the feature points' extent (for the paper's cell, on the work
    origin). Without a size, the points' extent with a 5 % margin.
    """
    xs = [p.nominal_x for p in points] or [0.0]
    ys = [p.nominal_y for p in points] or [0.0]
    cx, cy = (min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2
    config = station.config.get("panel") if isinstance(station.config, dict) else None
    if isinstance(config, dict) and "size_mm" in config:
        half_x, half_y = (float(v) / 2 for v in config["size_mm"])
        name = str(config.get("name", "panel"))
    else:
        margin = 0.05 * max(max(xs) - min(xs), max(ys) - min(ys), 1.0)
        half_x, half_y = (max(xs) - min(xs)) / 2 + margin, (max(ys) - min(ys)) / 2 + margin
        name = "extent of the feature points"
    x0, x1, y0, y1 = cx - half_x, cx + half_x, cy - half_y, cy + half_y
    return Panel(name=name, outline_mm=[(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)])


@router.get("/{station}/context", response_model=ContextPublic, responses=ERRORS)
def context(station: Name, session: SessionDep, _caller: ReaderCaller) -> ContextPublic:
    """What the dashboard's filters offer, and the panel outline for the map."""
    st = get_station(session, station)
    sensors = sensors_of(session, st.id)
    sensor_names = {s.id: s.name for s in sensors}
    points = points_of(session, st.id)
    calibrations = []
    for sensor in sensors:
        active_id = calibration_service.active_calibration_id(session, sensor.id)
        rows, _events = calibration_service.history(session, sensor)
        calibrations += [
            ContextCalibration(
                id=c.id, sensor=sensor.name, created_at=c.created_at, active=c.id == active_id
            )
            for c in rows
        ]
    sets, active_set = offset_service.list_offset_sets(session, station)
    count, first, last = session.execute(
        select(
            func.count(Product.id), func.min(Product.measured_at), func.max(Product.measured_at)
        ).where(Product.station_id == st.id)
    ).one()
    return ContextPublic(
        station=st.name,
        points=[
            ContextPoint(
                name=p.name,
                sensor=sensor_names[p.sensor_id],
                nominal_mm=(p.nominal_x, p.nominal_y, p.nominal_z),
                tolerance_mm=(p.tol_x, p.tol_y, p.tol_z),
                rps_role=p.rps_role,
            )
            for p in points
        ],
        calibrations=sorted(calibrations, key=lambda c: c.id),
        offset_sets=[
            ContextOffsetSet(
                id=s.id,
                created_at=s.created_at,
                note=s.note,
                products=len(s.product_ids),
                active=s.id == active_set,
            )
            for s in sets
        ],
        products=int(count),
        first_measured_at=_utc(first),
        last_measured_at=_utc(last),
        panel=_panel(st, points),
    )


# --- window ----------------------------------------------------------------------------


class WindowPublic(BaseModel):
    start: datetime | None
    end: datetime | None
    #: Products in ``[start, end)``; 0 when the filters match none (``empty``).
    products: int
    #: Of those, products measured with another calibration or offset set than chosen.
    other: int
    empty: bool


#: Half-open windows: the last product of a range is included by ending just after it.
_TICK = timedelta(microseconds=1)


def _product_time(session: Session, station: Station, serial: str, field: str) -> datetime:
    moment = session.scalar(
        select(Product.measured_at)
        .where(Product.station_id == station.id, Product.serial == serial)
        .order_by(Product.cycle.desc())
        .limit(1)
    )
    if moment is None:
        raise InvalidError(f"no product {serial!r} on this station", field)
    utc = _utc(moment)
    assert utc is not None
    return utc


def _calibration_filter(
    session: Session, station: Station, calibration_id: int
) -> tuple[Any, tuple[datetime | None, datetime | None]]:
    """(condition on products, time span of its products) for products using a calibration."""
    calibration = session.get(Calibration, calibration_id)
    if calibration is None or calibration.station_id != station.id:
        raise InvalidError(f"no calibration {calibration_id} on this station", "calibration")
    # Every product has every point: one point of the calibration's sensor names them all,
    # which keeps the scan on the (point, time) index.
    point_id = session.scalar(
        select(FeaturePoint.id)
        .where(FeaturePoint.sensor_id == calibration.sensor_id)
        .order_by(FeaturePoint.ordinal)
        .limit(1)
    )
    if point_id is None:
        raise InvalidError("the calibration's sensor measures no point", "calibration")
    pm = PointMeasurement
    first, last = session.execute(
        select(func.min(pm.measured_at), func.max(pm.measured_at)).where(
            pm.point_id == point_id, pm.calibration_id == calibration_id
        )
    ).one()
    condition = exists().where(
        pm.product_id == Product.id, pm.point_id == point_id, pm.calibration_id == calibration_id
    )
    return condition, (_utc(first), _utc(last))


def resolve_window(
    session: Session,
    station: Station,
    start: datetime | None,
    end: datetime | None,
    first_serial: str | None,
    last_serial: str | None,
    calibration: int | None,
    offset_set: int | None,
) -> WindowPublic:
    """The time window ``[start, end)`` the filters select, and how many products it holds."""
    starts = [s for s in (_utc(start),) if s is not None]
    ends = [e for e in (_utc(end),) if e is not None]
    if starts and ends and ends[0] <= starts[0]:
        raise InvalidError("end must be after start", "end")
    empty = False
    if first_serial is not None:
        starts.append(_product_time(session, station, first_serial, "first_serial"))
    if last_serial is not None:
        last = _product_time(session, station, last_serial, "last_serial")
        if first_serial is not None and last < starts[-1]:
            raise InvalidError("the last product is measured before the first", "last_serial")
        ends.append(last + _TICK)
    conditions: list[Any] = []
    if calibration is not None:
        condition, (first, last_) = _calibration_filter(session, station, calibration)
        conditions.append(condition)
        if first is None or last_ is None:
            empty = True
        else:
            starts.append(first)
            ends.append(last_ + _TICK)
    if offset_set is not None:
        chosen = session.get(OffsetSet, offset_set)
        if chosen is None or chosen.station_id != station.id:
            raise InvalidError(f"no offset set {offset_set} on this station", "offset_set")
        first, last_ = session.execute(
            select(func.min(Product.measured_at), func.max(Product.measured_at)).where(
                Product.station_id == station.id, Product.offset_set_id == offset_set
            )
        ).one()
        conditions.append(Product.offset_set_id == offset_set)
        if first is None or last_ is None:
            empty = True
        else:
            starts.append(_utc(first) or first)
            ends.append((_utc(last_) or last_) + _TICK)
    lo = max(starts) if starts else None
    hi = min(ends) if ends else None
    if lo is not None and hi is not None and hi <= lo:
        empty = True
    if empty:
        return WindowPublic(start=lo, end=hi, products=0, other=0, empty=True)
    in_window = [
        Product.station_id == station.id,
        *dashboard_service.time_range(Product.measured_at, lo, hi),
    ]
    products = session.scalar(select(func.count(Product.id)).where(*in_window)) or 0
    other = 0
    if conditions:
        matching = session.scalar(
            select(func.count(Product.id)).where(*in_window, and_(*conditions))
        )
        other = products - int(matching or 0)
    return WindowPublic(start=lo, end=hi, products=products, other=other, empty=products == 0)


@router.get("/{station}/window", response_model=WindowPublic, responses=ERRORS)
def window(
    station: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    start: datetime | None = Start,
    end: datetime | None = End,
    first_serial: Name | None = FirstSerial,
    last_serial: Name | None = LastSerial,
    calibration: int | None = Query(
        default=None, ge=1, le=2**31 - 1, description="Products measured with this calibration."
    ),
    offset_set: int | None = Query(
        default=None, ge=1, le=2**31 - 1, description="Products compensated by this offset set."
    ),
) -> WindowPublic:
    """The time window the dashboard's filters select (give it to the other routes)."""
    st = get_station(session, station)
    return resolve_window(
        session, st, start, end, first_serial, last_serial, calibration, offset_set
    )


# --- products and overview ---------------------------------------------------------------


class ProductRow(BaseModel):
    id: int
    serial: str
    cycle: int
    measured_at: datetime
    ok: bool
    nok_points: int
    offset_set_id: int | None
    cmm: bool


class ProductsPublic(BaseModel):
    data: list[ProductRow]
    #: Products in the window (``data`` holds at most ``limit`` of them, newest first).
    count: int


def _products(
    session: Session,
    station: Station,
    start: datetime | None,
    end: datetime | None,
    limit: int,
    cmm_only: bool = False,
) -> ProductsPublic:
    conditions = [
        Product.station_id == station.id,
        *dashboard_service.time_range(Product.measured_at, start, end),
    ]
    has_cmm = exists().where(CmmResult.product_id == Product.id)
    if cmm_only:
        conditions.append(has_cmm)
    count = session.scalar(select(func.count(Product.id)).where(*conditions)) or 0
    latest = (
        select(Product)
        .where(*conditions)
        .order_by(Product.measured_at.desc(), Product.id.desc())
        .limit(limit)
        .subquery("latest")
    )
    nok = (
        select(func.count(PointMeasurement.id))
        .where(PointMeasurement.product_id == latest.c.id, PointMeasurement.ok.is_(False))
        .scalar_subquery()
    )
    cmm = exists().where(CmmResult.product_id == latest.c.id)
    rows = session.execute(
        select(
            latest.c.id,
            latest.c.serial,
            latest.c.cycle,
            latest.c.measured_at,
            latest.c.ok,
            nok,
            latest.c.offset_set_id,
            cmm,
        ).order_by(latest.c.measured_at.desc(), latest.c.id.desc())
    ).all()
    return ProductsPublic(
        data=[
            ProductRow(
                id=r[0],
                serial=r[1],
                cycle=r[2],
                measured_at=_utc(r[3]) or r[3],
                ok=bool(r[4]),
                nok_points=int(r[5]),
                offset_set_id=r[6],
                cmm=bool(r[7]),
            )
            for r in rows
        ],
        count=int(count),
    )


@router.get("/{station}/products", response_model=ProductsPublic, responses=ERRORS)
def products(
    station: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    start: datetime | None = Start,
    end: datetime | None = End,
    limit: int = Query(default=50, ge=1, le=5000),
    cmm_only: bool = Query(default=False, description="Only products with a CMM result."),
) -> ProductsPublic:
    """The products of a window, newest first, with their NOK points and CMM coverage."""
    return _products(session, get_station(session, station), start, end, limit, cmm_only)


class ActiveCalibration(BaseModel):
    sensor: str
    id: int | None
    created_at: datetime | None
    age_days: float | None
    too_old: bool


class ActiveOffset(BaseModel):
    id: int
    created_at: datetime
    note: str
    products: int


class Warning(BaseModel):
    kind: Literal["calibration_missing", "calibration_age", "drift"]
    message: str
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


def _drift_warnings(
    session: Session,
    station: Station,
    start: datetime | None,
    end: datetime | None,
    recent_start: datetime,
    recent: int,
) -> list[Warning]:
    """Points whose latest products moved beyond ``tolerance - 3 sigma`` of the window."""
    whole = dashboard_service.point_statistics(session, station.name, start, end)
    latest = {
        row["point"]: row
        for row in dashboard_service.point_statistics(session, station.name, recent_start, end)
    }
    warnings = []
    for row in whole:
        for k, axis in enumerate(row["axes"]):
            sigma = axis["std_mm"]
            recent_row = latest.get(row["point"])
            if sigma is None or recent_row is None:
                continue
            mean = recent_row["axes"][k]["mean_deviation_mm"]
            band = axis["tolerance_mm"] - 3.0 * sigma
            if mean is None or abs(mean) <= band:
                continue
            where = f"{row['point']} {axis['axis']}"
            latest_mean = f"mean deviation of the latest {recent} products {mean:+.3f} mm"
            if band > 0:
                why = f"is beyond its band ±{band:.3f} mm (tolerance - 3 sigma)"
            else:
                why = (
                    f"with a spread 3 sigma = {3.0 * sigma:.3f} mm over the window, wider "
                    f"than the tolerance ±{axis['tolerance_mm']:.3f} mm"
                )
            warnings.append(
                Warning(
                    kind="drift",
                    point=row["point"],
                    axis=axis["axis"],
                    message=f"{where}: {latest_mean} {why}: Cpk below {CPK_MINIMUM:g}",
                )
            )
    return warnings


@router.get("/{station}/overview", response_model=OverviewPublic, responses=ERRORS)
def overview(
    station: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    start: datetime | None = Start,
    end: datetime | None = End,
    max_calibration_age_days: float = Query(default=90.0, gt=0, le=36500),
    recent: int = Query(default=20, ge=2, le=10_000, description="Latest products for drift."),
    latest: int = Query(default=10, ge=1, le=200),
) -> OverviewPublic:
    """Counts, OK/NOK rate, latest products, what is in force, and warnings."""
    st = get_station(session, station)
    window_conditions = [
        Product.station_id == st.id,
        *dashboard_service.time_range(Product.measured_at, start, end),
    ]
    total, ok_count = session.execute(
        select(func.count(Product.id), func.sum(case((Product.ok.is_(True), 1), else_=0))).where(
            *window_conditions
        )
    ).one()
    total, ok_count = int(total), int(ok_count or 0)
    rows = _products(session, st, start, end, latest)

    now = datetime.now(UTC)
    calibrations, warnings = [], []
    for sensor in sensors_of(session, st.id):
        active_id = calibration_service.active_calibration_id(session, sensor.id)
        if active_id is None:
            calibrations.append(
                ActiveCalibration(
                    sensor=sensor.name, id=None, created_at=None, age_days=None, too_old=False
                )
            )
            warnings.append(
                Warning(
                    kind="calibration_missing",
                    sensor=sensor.name,
                    message=f"sensor {sensor.name} has no active calibration",
                )
            )
            continue
        made = _utc(calibration_service.get_calibration(session, active_id).created_at)
        assert made is not None
        age = (now - made).total_seconds() / 86400.0
        too_old = age > max_calibration_age_days
        calibrations.append(
            ActiveCalibration(
                sensor=sensor.name, id=active_id, created_at=made, age_days=age, too_old=too_old
            )
        )
        if too_old:
            warnings.append(
                Warning(
                    kind="calibration_age",
                    sensor=sensor.name,
                    message=(
                        f"sensor {sensor.name}: calibration {active_id} is {age:.0f} days old "
                        f"(more than {max_calibration_age_days:g})"
                    ),
                )
            )

    active_set_id = offset_service.active_offset_set_id(session, st.id)
    active_set = None
    if active_set_id is not None:
        chosen = offset_service.get_offset_set(session, active_set_id)
        active_set = ActiveOffset(
            id=chosen.id,
            created_at=_utc(chosen.created_at) or chosen.created_at,
            note=chosen.note,
            products=len(chosen.product_ids),
        )

    if total >= 2 * recent:
        recent_start = session.scalar(
            select(Product.measured_at)
            .where(*window_conditions)
            .order_by(Product.measured_at.desc(), Product.id.desc())
            .offset(recent - 1)
            .limit(1)
        )
        assert recent_start is not None
        warnings += _drift_warnings(session, st, start, end, _utc(recent_start) or now, recent)

    return OverviewPublic(
        products=total,
        ok=ok_count,
        nok=total - ok_count,
        ok_rate=ok_count / total if total else None,
        latest=rows.data,
        calibrations=calibrations,
        offset_set=active_set,
        warnings=warnings,
        max_calibration_age_days=max_calibration_age_days,
        recent=recent,
    )


# --- individuals chart -------------------------------------------------------------------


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
    #: The latest ``limit`` products of the window, oldest first, column by column.
    serials: list[str]
    measured_at: list[datetime]
    deviation_mm: list[float]
    ok: list[bool]
    truncated: bool


@router.get("/{station}/individuals", response_model=IndividualsPublic, responses=ERRORS)
def individuals(
    station: Name,
    point: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    axis: Axis = "z",
    start: datetime | None = Start,
    end: datetime | None = End,
    limit: int = Query(default=2000, ge=2, le=50_000),
) -> IndividualsPublic:
    """One point's deviation per product, the latest ``limit`` of the window, with the
    individuals chart's centre line and control limits over those products."""
    st = get_station(session, station)
    fp = _point(session, st, point)
    pm = PointMeasurement
    dev = getattr(pm, f"dev_{axis}")
    conditions = [pm.point_id == fp.id, *dashboard_service.time_range(pm.measured_at, start, end)]
    n = session.scalar(select(func.count()).select_from(pm).where(*conditions)) or 0
    latest = (
        select(pm.product_id, pm.measured_at, dev.label("d"), pm.ok)
        .where(*conditions)
        .order_by(pm.measured_at.desc(), pm.product_id.desc())
        .limit(limit)
        .subquery("latest")
    )
    previous = func.lag(latest.c.d).over(order_by=(latest.c.measured_at, latest.c.product_id))
    steps = select(latest.c.d, (latest.c.d - previous).label("step")).subquery("steps")
    centre, moving_range = session.execute(
        select(func.avg(steps.c.d), func.avg(func.abs(steps.c.step)))
    ).one()
    rows = session.execute(
        select(Product.serial, latest.c.measured_at, latest.c.d, latest.c.ok)
        .join(Product, Product.id == latest.c.product_id)
        .order_by(latest.c.measured_at, latest.c.product_id)
    ).all()
    half = None if moving_range is None else I_CHART_FACTOR * float(moving_range)
    return IndividualsPublic(
        point=fp.name,
        axis=axis,
        n=int(n),
        tolerance_mm=float(getattr(fp, f"tol_{axis}")),
        centre_mm=None if centre is None else float(centre),
        moving_range_mm=None if moving_range is None else float(moving_range),
        ucl_mm=None if half is None else float(centre) + half,
        lcl_mm=None if half is None else float(centre) - half,
        serials=[r[0] for r in rows],
        measured_at=[_utc(r[1]) or r[1] for r in rows],
        deviation_mm=[float(r[2]) for r in rows],
        ok=[bool(r[3]) for r in rows],
        truncated=int(n) > len(rows),
    )


# --- one vector against the CMM ----------------------------------------------------------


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


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


@router.get("/{station}/vector", response_model=VectorPublic, responses=ERRORS)
def vector(
    station: Name,
    point: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    axis: Axis = "z",
    start: datetime | None = Start,
    end: datetime | None = End,
) -> VectorPublic:
    """One vector's hybrid against CMM pairs with r, the fitted line and the deviations."""
    st = get_station(session, station)
    fp = _point(session, st, point)
    cmm = CmmResult
    nominal = getattr(fp, f"nominal_{axis}")
    rows = session.execute(
        select(
            Product.serial, getattr(cmm, f"hybrid_{axis}") - nominal, getattr(cmm, axis) - nominal
        )
        .join(Product, Product.id == cmm.product_id)
        .where(cmm.point_id == fp.id, *dashboard_service.time_range(cmm.measured_at, start, end))
        .order_by(cmm.measured_at, cmm.product_id)
    ).all()
    hybrid = np.array([float(r[1]) for r in rows])
    measured = np.array([float(r[2]) for r in rows])
    n = len(rows)
    r = slope = intercept = mean = std = d_stat = p = None
    if n >= 2:
        r = _finite(float(pearson_r(hybrid, measured)))
        spread = float(np.sum((measured - measured.mean()) ** 2))
        if spread > 0:
            slope = float(np.sum((measured - measured.mean()) * (hybrid - hybrid.mean())) / spread)
            intercept = float(hybrid.mean() - slope * measured.mean())
        deviation = hybrid - measured
        mean, std = float(deviation.mean()), float(deviation.std(ddof=1))
        if n >= dashboard_service.LILLIEFORS_MIN_N:
            d = lilliefors_statistic(deviation[:, None])
            d_stat = _finite(float(d[0]))
            p = _finite(float(lilliefors_pvalue(d, n)[0]))
    elif n == 1:
        mean = float(hybrid[0] - measured[0])
    return VectorPublic(
        point=fp.name,
        axis=axis,
        n=n,
        serials=[row[0] for row in rows],
        hybrid_mm=hybrid.tolist(),
        cmm_mm=measured.tolist(),
        correlation=r,
        slope=slope,
        intercept_mm=intercept,
        mean_deviation_mm=mean,
        std_deviation_mm=std,
        lilliefors_d=d_stat,
        lilliefors_p=p,
    )
