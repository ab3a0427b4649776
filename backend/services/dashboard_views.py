"""Read-only views the quality dashboard needs beside :mod:`backend.services.dashboards`.

- :func:`context`: what the filters offer (points, calibrations, offset sets, the
  products' time span) and the panel outline for the map.
- :func:`resolve_window`: turns the dashboard's filters (time range, a product range by
  serial, a calibration, an offset set) into the one time window ``[start, end)`` that
  the dashboard, correlation, trend and export routes take. Products are stored in
  production order, so a run of products, and the products a calibration or an offset
  set was used for, is a time window; when a calibration or an offset set was in force in
  more than one period, the window also holds products measured otherwise, and ``other``
  counts them.
- :func:`overview`: counts, OK/NOK rate, latest products, calibrations and offset set in
  force, and warnings (a calibration older than a set age; a point drifting out of its
  band: the mean deviation of the latest products beyond ``tolerance - 3 sigma`` of the
  window, where Cpk drops below 1).
- :func:`products`: the products of a window, newest first.
- :func:`individuals`: one point and axis per product (the latest ``limit`` of the
  window) with the individuals (I-MR) chart's centre ``mean`` and limits
  ``mean +/- 2.66 MR`` (``3 MR / d2``, ``d2 = 1.128``), ``MR`` the mean moving range of
  consecutive products, over the products drawn.
- :func:`vector`: one vector's hybrid against CMM pairs (relative to nominal, mm) and
  :func:`backend.engine.correlation.vector_agreement` of them (Eq. 26 r, the line, the
  deviations' normal and Lilliefors D and p, section 4.3).

Every aggregate over the products is computed by the database; only the rows a chart
draws come into Python. Each function answers a dict of the fields of its schema in
``backend/api/schemas/dashboards.py``.
"""

from __future__ import annotations

import dataclasses
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy import and_, case, exists, func, select
from sqlalchemy.orm import Session

from backend.engine.correlation import vector_agreement
from backend.engine.run_rules import rule_points
from backend.services import calibrations as calibration_service
from backend.services import drift_checks
from backend.services import offsets as offset_service
from backend.services.dashboards import point_of, point_statistics
from backend.services.errors import InvalidError
from backend.services.spc_alarms import sigma_of
from backend.services.stations import get_station, point_summary, points_of, sensors_of
from backend.services.times import time_range, utc
from backend.station.config import station_from_dict
from db.models import (
    Calibration,
    CmmResult,
    FeaturePoint,
    OffsetSet,
    PointMeasurement,
    Product,
    Station,
)

#: I-chart limit factor 3 / d2 for moving ranges of two (d2 = 1.128).
I_CHART_FACTOR = 3.0 / 1.128
#: MR-chart upper limit factor D4 for moving ranges of two (its lower limit is 0).
MR_CHART_FACTOR = 3.267
#: Cpk bands the dashboard colours by: capable, watch, out.
CPK_CAPABLE = 1.33
CPK_MINIMUM = 1.0
#: Half-open windows: the last product of a range is included by ending just after it.
_TICK = timedelta(microseconds=1)


# --- context ---------------------------------------------------------------------------


def _panel(station: Station, points: list[FeaturePoint]) -> dict[str, Any]:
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
    return {"name": name, "outline_mm": [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]}


def context(session: Session, station_name: str) -> dict[str, Any]:
    """What the dashboard's filters offer, and the panel outline for the map."""
    st = get_station(session, station_name)
    sensors = sensors_of(session, st.id)
    sensor_names = {s.id: s.name for s in sensors}
    points = points_of(session, st.id)
    calibrations = []
    for sensor in sensors:
        active_id = calibration_service.active_calibration_id(session, sensor.id)
        rows, _events = calibration_service.history(session, sensor)
        calibrations += [
            {
                "id": c.id,
                "sensor": sensor.name,
                "kind": c.kind,
                "created_at": c.created_at,
                "active": c.id == active_id,
            }
            for c in rows
        ]
    sets, active_set = offset_service.list_offset_sets(session, station_name)
    count, first, last = session.execute(
        select(
            func.count(Product.id), func.min(Product.measured_at), func.max(Product.measured_at)
        ).where(Product.station_id == st.id)
    ).one()
    return {
        "station": st.name,
        "points": [point_summary(p, sensor_names[p.sensor_id]) for p in points],
        "calibrations": sorted(calibrations, key=lambda c: c["id"]),
        "offset_sets": [
            {
                "id": s.id,
                "created_at": s.created_at,
                "note": s.note,
                "products": len(s.product_ids),
                "active": s.id == active_set,
            }
            for s in sets
        ],
        "products": int(count),
        "first_measured_at": utc(first),
        "last_measured_at": utc(last),
        "panel": _panel(st, points),
    }


# --- window ----------------------------------------------------------------------------


def _product_time(session: Session, station: Station, serial: str, field: str) -> datetime:
    moment = session.scalar(
        select(Product.measured_at)
        .where(Product.station_id == station.id, Product.serial == serial)
        .order_by(Product.cycle.desc())
        .limit(1)
    )
    if moment is None:
        raise InvalidError(f"no product {serial!r} on this station", field)
    return utc(moment)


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
    return condition, (utc(first), utc(last))


def _offset_set_filter(
    session: Session, station: Station, offset_set_id: int
) -> tuple[Any, tuple[datetime | None, datetime | None]]:
    """(condition on products, time span of its products) for products an offset set
    compensated."""
    chosen = session.get(OffsetSet, offset_set_id)
    if chosen is None or chosen.station_id != station.id:
        raise InvalidError(f"no offset set {offset_set_id} on this station", "offset_set")
    first, last = session.execute(
        select(func.min(Product.measured_at), func.max(Product.measured_at)).where(
            Product.station_id == station.id, Product.offset_set_id == offset_set_id
        )
    ).one()
    return Product.offset_set_id == offset_set_id, (utc(first), utc(last))


def resolve_window(
    session: Session,
    station_name: str,
    start: datetime | None,
    end: datetime | None,
    first_serial: str | None,
    last_serial: str | None,
    calibration: int | None,
    offset_set: int | None,
) -> dict[str, Any]:
    """The time window ``[start, end)`` the filters select, and how many products it holds."""
    station = get_station(session, station_name)
    starts = [s for s in (utc(start),) if s is not None]
    ends = [e for e in (utc(end),) if e is not None]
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
    filters = []
    if calibration is not None:
        filters.append(_calibration_filter(session, station, calibration))
    if offset_set is not None:
        filters.append(_offset_set_filter(session, station, offset_set))
    for condition, (first, last_) in filters:
        conditions.append(condition)
        if first is None or last_ is None:
            empty = True
        else:
            starts.append(first)
            ends.append(last_ + _TICK)
    lo = max(starts) if starts else None
    hi = min(ends) if ends else None
    if hi is None and not empty:
        # An open end is pinned to the latest product stored now, so that every view of
        # one Apply reads the same products while the line goes on posting (else the
        # window line, the overview and the point table count 154, 155 and 158).
        latest = session.scalar(
            select(func.max(Product.measured_at)).where(
                Product.station_id == station.id, *time_range(Product.measured_at, lo, None)
            )
        )
        hi = None if latest is None else utc(latest) + _TICK
    if lo is not None and hi is not None and hi <= lo:
        empty = True
    if empty:
        return {"start": lo, "end": hi, "products": 0, "other": 0, "empty": True}
    in_window = [Product.station_id == station.id, *time_range(Product.measured_at, lo, hi)]
    products = session.scalar(select(func.count(Product.id)).where(*in_window)) or 0
    other = 0
    if conditions:
        matching = session.scalar(
            select(func.count(Product.id)).where(*in_window, and_(*conditions))
        )
        other = products - int(matching or 0)
    return {"start": lo, "end": hi, "products": products, "other": other, "empty": products == 0}


# --- products and overview ---------------------------------------------------------------


def products(
    session: Session,
    station_name: str,
    start: datetime | None,
    end: datetime | None,
    limit: int,
    cmm_only: bool = False,
) -> dict[str, Any]:
    """The products of a window, newest first, with their NOK points and CMM coverage."""
    station = get_station(session, station_name)
    conditions = [Product.station_id == station.id, *time_range(Product.measured_at, start, end)]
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
            nok.label("nok_points"),
            latest.c.offset_set_id,
            cmm.label("cmm"),
        ).order_by(latest.c.measured_at.desc(), latest.c.id.desc())
    ).mappings()
    data = [
        {
            **row,
            "measured_at": utc(row["measured_at"]),
            "ok": bool(row["ok"]),
            "nok_points": int(row["nok_points"]),
            "cmm": bool(row["cmm"]),
        }
        for row in rows
    ]
    return {"data": data, "count": int(count)}


def _drift_warnings(
    session: Session,
    station: Station,
    start: datetime | None,
    end: datetime | None,
    recent_start: datetime,
    recent: int,
) -> list[dict[str, Any]]:
    """Points whose latest products moved beyond ``tolerance - 3 sigma`` of the window."""
    whole = point_statistics(session, station.name, start, end)
    latest = {
        row["point"]: row for row in point_statistics(session, station.name, recent_start, end)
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
                {
                    "kind": "drift",
                    "point": row["point"],
                    "axis": axis["axis"],
                    "message": f"{where}: {latest_mean} {why}: Cpk below {CPK_MINIMUM:g}",
                }
            )
    return warnings


def _calibrations_in_force(
    session: Session, station: Station, max_age_days: float
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Each sensor's active calibration and its age, and the warnings of missing or too
    old ones."""
    now = datetime.now(UTC)
    calibrations: list[dict[str, Any]] = []
    warnings: list[dict[str, Any]] = []
    for sensor in sensors_of(session, station.id):
        active_id = calibration_service.active_calibration_id(session, sensor.id)
        if active_id is None:
            calibrations.append(
                {"sensor": sensor.name, "id": None, "created_at": None, "age_days": None,
                 "too_old": False}
            )  # fmt: skip
            warnings.append(
                {
                    "kind": "calibration_missing",
                    "sensor": sensor.name,
                    "message": f"sensor {sensor.name} has no active calibration",
                }
            )
            continue
        made = utc(calibration_service.get_calibration(session, active_id).created_at)
        age = (now - made).total_seconds() / 86400.0
        too_old = age > max_age_days
        calibrations.append(
            {"sensor": sensor.name, "id": active_id, "created_at": made, "age_days": age,
             "too_old": too_old}
        )  # fmt: skip
        if too_old:
            warnings.append(
                {
                    "kind": "calibration_age",
                    "sensor": sensor.name,
                    "message": (
                        f"sensor {sensor.name}: calibration {active_id} is {age:.0f} days old "
                        f"(more than {max_age_days:g})"
                    ),
                }
            )
    return calibrations, warnings


def overview(
    session: Session,
    station_name: str,
    start: datetime | None,
    end: datetime | None,
    max_calibration_age_days: float,
    recent: int,
    latest: int,
) -> dict[str, Any]:
    """Counts, OK/NOK rate, latest products, what is in force, and warnings."""
    st = get_station(session, station_name)
    window_conditions = [Product.station_id == st.id, *time_range(Product.measured_at, start, end)]
    total, ok_count = session.execute(
        select(func.count(Product.id), func.sum(case((Product.ok.is_(True), 1), else_=0))).where(
            *window_conditions
        )
    ).one()
    total, ok_count = int(total), int(ok_count or 0)
    rows = products(session, station_name, start, end, latest)
    calibrations, warnings = _calibrations_in_force(session, st, max_calibration_age_days)

    active_set_id = offset_service.active_offset_set_id(session, st.id)
    active_set = None
    if active_set_id is not None:
        chosen = offset_service.get_offset_set(session, active_set_id)
        active_set = {
            "id": chosen.id,
            "created_at": utc(chosen.created_at),
            "note": chosen.note,
            "products": len(chosen.product_ids),
        }

    if total >= 2 * recent:
        recent_start = session.scalar(
            select(Product.measured_at)
            .where(*window_conditions)
            .order_by(Product.measured_at.desc(), Product.id.desc())
            .offset(recent - 1)
            .limit(1)
        )
        assert recent_start is not None
        warnings += _drift_warnings(session, st, start, end, utc(recent_start), recent)
    warnings += drift_checks.drift_check_warnings(session, st.id)

    return {
        "products": total,
        "ok": ok_count,
        "nok": total - ok_count,
        "ok_rate": ok_count / total if total else None,
        "latest": rows["data"],
        "calibrations": calibrations,
        "offset_set": active_set,
        "warnings": warnings,
        "max_calibration_age_days": max_calibration_age_days,
        "recent": recent,
    }


# --- individuals chart -------------------------------------------------------------------


def individuals(
    session: Session,
    station_name: str,
    point: str,
    axis: str,
    start: datetime | None,
    end: datetime | None,
    limit: int,
) -> dict[str, Any]:
    """One point's deviation per product, the latest ``limit`` of the window, with the
    individuals chart's centre line and control limits over those products."""
    station = get_station(session, station_name)
    fp = point_of(session, station.id, point)
    pm = PointMeasurement
    dev = getattr(pm, f"dev_{axis}")
    conditions = [pm.point_id == fp.id, *time_range(pm.measured_at, start, end)]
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
    deviation = np.array([float(r[2]) for r in rows])
    sigma = sigma_of(None if moving_range is None else float(moving_range))
    rules = station_from_dict(station.config).spc.rules
    flagged = {} if sigma is None else rule_points(deviation, float(centre), sigma, rules)
    return {
        "point": fp.name,
        "axis": axis,
        "n": int(n),
        "tolerance_mm": float(getattr(fp, f"tol_{axis}")),
        "centre_mm": None if centre is None else float(centre),
        "moving_range_mm": None if moving_range is None else float(moving_range),
        "ucl_mm": None if half is None else float(centre) + half,
        "lcl_mm": None if half is None else float(centre) - half,
        "mr_ucl_mm": None if moving_range is None else MR_CHART_FACTOR * float(moving_range),
        "datum": len(rows) >= 2 and sigma is None,
        "rules": list(rules),
        "rule_points": {rule: at for rule, at in flagged.items() if at},
        "serials": [r[0] for r in rows],
        "measured_at": [utc(r[1]) for r in rows],
        "deviation_mm": [float(r[2]) for r in rows],
        "ok": [bool(r[3]) for r in rows],
        "truncated": int(n) > len(rows),
    }


# --- one vector against the CMM ----------------------------------------------------------


def vector(
    session: Session,
    station_name: str,
    point: str,
    axis: str,
    start: datetime | None,
    end: datetime | None,
) -> dict[str, Any]:
    """One vector's hybrid against CMM pairs with r, the fitted line and the deviations."""
    fp = point_of(session, get_station(session, station_name).id, point)
    cmm = CmmResult
    nominal = getattr(fp, f"nominal_{axis}")
    rows = session.execute(
        select(
            Product.serial, getattr(cmm, f"hybrid_{axis}") - nominal, getattr(cmm, axis) - nominal
        )
        .join(Product, Product.id == cmm.product_id)
        .where(cmm.point_id == fp.id, *time_range(cmm.measured_at, start, end))
        .order_by(cmm.measured_at, cmm.product_id)
    ).all()
    hybrid = np.array([float(r[1]) for r in rows])
    measured = np.array([float(r[2]) for r in rows])
    return {
        "point": fp.name,
        "axis": axis,
        "n": len(rows),
        "serials": [row[0] for row in rows],
        "hybrid_mm": hybrid.tolist(),
        "cmm_mm": measured.tolist(),
        **dataclasses.asdict(vector_agreement(hybrid, measured)),
    }
