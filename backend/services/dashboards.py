"""Quality dashboards, aggregated by the database (no product rows come into Python).

- :func:`point_statistics`: per point and axis, the deviation from nominal of the
  compensated value (n, mean, standard deviation, min, max), NOK counts, and Cp/Cpk
  against the point's tolerance (+/- t: Cp = 2t / 6 sigma, Cpk = (t - |mean|) / 3 sigma).
- :func:`correlation`: per point and axis over the products with a CMM result, the mean
  deviation (compensated hybrid minus CMM), Pearson r (Eq. 26, in its sums form, on values
  relative to nominal, which leaves r unchanged and keeps the sums well conditioned), the
  Lilliefors statistic of the deviations (section 4.3) and its p-value, and the bins of
  the paper's Table 1.
- :func:`trend`: per time bucket (hour or day, UTC) and axis, mean deviation and NOK count.

The Lilliefors statistic ``D = max_i max(i/n - F(z_i), F(z_i) - (i-1)/n)`` with
``z_i`` the standardised sorted deviations is computed with window functions; the normal
CDF ``F`` is Abramowitz & Stegun 26.2.17 (error < 7.5e-8). Only the p-value of each
``(D, n)`` comes from statsmodels' Lilliefors table.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import Float, and_, case, cast, false, func, literal, or_, select, union_all
from sqlalchemy.orm import Session
from sqlalchemy.sql.elements import ColumnElement

from backend.engine.correlation import (
    CORRELATION_BINS,
    DEVIATION_BINS,
    capability,
    correlation_bin,
    deviation_bin,
    lilliefors_p_by_size,
    table_1_bins,
)
from backend.engine.frames import AXES
from backend.services.errors import InvalidError
from backend.services.stations import get_station
from backend.services.times import check_range, time_range, utc
from db.models import CmmDaily, CmmResult, FeaturePoint, PointDaily, PointMeasurement

#: The Lilliefors test uses each point's latest CMM'd products in range, as many as the
#: paper's follow-up study (30): over a year's thousands it would reject any real process.
LILLIEFORS_N = 30


#: A vector whose spread over the products is below this (mm) does not vary: a datum of
#: the 3-2-1 frame (a locating point's axis the frame fixes by construction), not a
#: measured variable, so it has no capability (its Cp would be some 10^12).
DATUM_SPREAD_MM = 1e-6


def _std(sum_: Any, sum_sq: Any, n: Any) -> ColumnElement[Any]:
    """Sample standard deviation from sums, NULL below two values, never sqrt(< 0)."""
    variance = (sum_sq - sum_ * sum_ / n) / (n - 1)
    return case(
        (n < 2, None),
        (variance <= 0, literal(0.0)),
        else_=func.sqrt(variance),
    )


def _day_start(moment: datetime) -> datetime:
    return moment.replace(hour=0, minute=0, second=0, microsecond=0)


def _segments(
    start: datetime | None, end: datetime | None
) -> tuple[tuple[str | None, str | None] | None, list[tuple[datetime | None, datetime | None]]]:
    """Split ``[start, end)`` into whole UTC days (read from the rollups) and the partial
    days at either end (read from the point rows): ``((first day, day after), raw ranges)``.
    """
    start, end = utc(start), utc(end)
    first = None if start is None else _day_start(start)
    if first is not None and start is not None and first < start:
        first += timedelta(days=1)
    last = None if end is None else _day_start(end)
    if first is not None and last is not None and first >= last:
        return None, [(start, end)]
    raw: list[tuple[datetime | None, datetime | None]] = []
    if start is not None and first is not None and start < first:
        raw.append((start, first))
    if end is not None and last is not None and last < end:
        raw.append((last, end))
    days = (
        None if first is None else first.strftime("%Y-%m-%d"),
        None if last is None else last.strftime("%Y-%m-%d"),
    )
    return days, raw


def _aggregates(
    session: Session,
    station_id: int,
    start: datetime | None,
    end: datetime | None,
    point_id: int | None = None,
    by_day: bool = False,
) -> Any:
    """Per point (and day): n, nok and per axis sum, sum of squares, min, max of ``dev``.

    Whole days come from ``point_daily``, partial days from ``point_measurements``.
    """
    pd, pm, fp = PointDaily, PointMeasurement, FeaturePoint
    days, raw = _segments(start, end)
    parts = []
    if days is not None:
        conditions = [fp.station_id == station_id]
        if days[0] is not None:
            conditions.append(pd.day >= days[0])
        if days[1] is not None:
            conditions.append(pd.day < days[1])
        if point_id is not None:
            conditions.append(pd.point_id == point_id)
        parts.append(
            select(
                pd.point_id, pd.day.label("day"), pd.n, pd.nok,
                *(getattr(pd, f"{k}_{a}") for k in ("s", "ss", "min", "max") for a in AXES),
            )
            .join(fp, fp.id == pd.point_id)
            .where(*conditions)
        )  # fmt: skip
    for lo, hi in raw:
        conditions = [fp.station_id == station_id, *time_range(pm.measured_at, lo, hi)]
        if point_id is not None:
            conditions.append(pm.point_id == point_id)
        day = _bucket(session, pm.measured_at, "day") if by_day else literal("")
        parts.append(
            select(
                pm.point_id, day.label("day"), func.count(pm.id).label("n"),
                func.sum(case((pm.ok.is_(False), 1), else_=0)).label("nok"),
                *(func.sum(getattr(pm, f"dev_{a}")).label(f"s_{a}") for a in AXES),
                *(func.sum(getattr(pm, f"dev_{a}") * getattr(pm, f"dev_{a}")).label(f"ss_{a}")
                  for a in AXES),
                *(func.min(getattr(pm, f"dev_{a}")).label(f"min_{a}") for a in AXES),
                *(func.max(getattr(pm, f"dev_{a}")).label(f"max_{a}") for a in AXES),
            )
            .join(fp, fp.id == pm.point_id)
            .where(*conditions)
            .group_by(pm.point_id, *([day] if by_day else []))
        )  # fmt: skip
    if not parts:
        return None
    return (union_all(*parts) if len(parts) > 1 else parts[0]).subquery("parts")


def _sums(parts: Any) -> list[Any]:
    n = func.sum(parts.c.n)
    columns: list[Any] = [n.label("n"), func.sum(parts.c.nok).label("nok")]
    for a in AXES:
        s, ss = func.sum(parts.c[f"s_{a}"]), func.sum(parts.c[f"ss_{a}"])
        columns += [
            (s / n).label(f"mean_{a}"),
            _std(s, ss, n).label(f"std_{a}"),
            func.min(parts.c[f"min_{a}"]).label(f"min_{a}"),
            func.max(parts.c[f"max_{a}"]).label(f"max_{a}"),
        ]
    return columns


def point_of(session: Session, station_id: int, name: str) -> FeaturePoint:
    """The station's feature point ``name``; refused (field ``point``) if it has none."""
    point = session.scalar(
        select(FeaturePoint).where(FeaturePoint.station_id == station_id, FeaturePoint.name == name)
    )
    if point is None:
        raise InvalidError(f"unknown point {name!r}", "point")
    return point


def point_statistics(
    session: Session, station_name: str, start: datetime | None, end: datetime | None
) -> list[dict[str, Any]]:
    """Per point and axis: deviation statistics, NOK count and Cp/Cpk (compensated values)."""
    station = get_station(session, station_name)
    check_range(start, end)
    parts = _aggregates(session, station.id, start, end)
    fp = FeaturePoint
    query = (
        select(fp.name, fp.tol_x, fp.tol_y, fp.tol_z, *_sums(parts))
        .select_from(parts)
        .join(fp, fp.id == parts.c.point_id)
        .group_by(fp.id, fp.name, fp.ordinal, fp.tol_x, fp.tol_y, fp.tol_z)
        .order_by(fp.ordinal)
    )
    out = []
    for row in session.execute(query).mappings():
        axes = []
        for a in AXES:
            tol = row[f"tol_{a}"]
            std = row[f"std_{a}"]
            datum = int(row["n"]) >= 2 and std is not None and std < DATUM_SPREAD_MM
            cp, cpk = (None, None) if datum else capability(tol, row[f"mean_{a}"], std)
            axes.append(
                {
                    "axis": a,
                    "mean_deviation_mm": row[f"mean_{a}"],
                    "std_mm": row[f"std_{a}"],
                    "min_mm": row[f"min_{a}"],
                    "max_mm": row[f"max_{a}"],
                    "tolerance_mm": tol,
                    "cp": cp,
                    "cpk": cpk,
                    "datum": datum,
                }
            )
        out.append({"point": row["name"], "n": int(row["n"]), "nok": int(row["nok"]), "axes": axes})
    return out


def _normal_cdf(z: Any) -> ColumnElement[Any]:
    """Phi(z) by Abramowitz & Stegun 26.2.17, as an SQL expression."""
    b = (0.319381530, -0.356563782, 1.781477937, -1.821255978, 1.330274429)
    az = func.abs(z)
    t = 1.0 / (1.0 + 0.2316419 * az)
    poly = t * (b[0] + t * (b[1] + t * (b[2] + t * (b[3] + t * b[4]))))
    upper = 1.0 - 0.3989422804014327 * func.exp(-0.5 * az * az) * poly
    return case((z >= 0, upper), else_=1.0 - upper)


def _latest_pairs(
    session: Session, station_id: int, start: datetime | None, end: datetime | None
) -> Any:
    """(point, axis, d = hybrid - CMM) of the latest :data:`LILLIEFORS_N` CMM'd products
    of each point in range: the sample of the Lilliefors test.

    Two statements, each an index range per point on ``cmm_results (point_id,
    measured_at)``: the time of each point's ``LILLIEFORS_N``-th latest result in range
    (its cutoff), then the results from the cutoffs on, as one OR of per-point ranges whose
    bounds are values, so that PostgreSQL plans for 30 rows a point (a join on computed
    cutoffs it plans for a third of the table, and compiles it with JIT).
    """
    fp, cmm = FeaturePoint, CmmResult
    in_range = time_range(cmm.measured_at, start, end)
    nth_latest = (
        select(cmm.measured_at)
        .where(cmm.point_id == fp.id, *in_range)
        .order_by(cmm.measured_at.desc())
        .offset(LILLIEFORS_N - 1)
        .limit(1)
        .correlate(fp)
        .scalar_subquery()
    )
    first = utc(start)
    ranges = []
    for point_id, cutoff in session.execute(
        select(fp.id, nth_latest).where(fp.station_id == station_id).order_by(fp.id)
    ):
        if cutoff is not None:
            ranges.append(and_(cmm.point_id == point_id, cmm.measured_at >= cutoff))
        elif first is not None:  # fewer than LILLIEFORS_N in range: all of them
            ranges.append(and_(cmm.point_id == point_id, cmm.measured_at >= first))
        else:
            ranges.append(cmm.point_id == point_id)
    # Each cutoff is in range, so only the end bounds the ranges further.
    until = time_range(cmm.measured_at, None, end)
    sample = (
        select(
            cmm.point_id.label("point_id"),
            *((getattr(cmm, f"hybrid_{a}") - getattr(cmm, a)).label(f"d_{a}") for a in AXES),
        )
        .where(or_(false(), *ranges), *until)
        .cte("sample")
    )
    selects = [
        select(sample.c.point_id, literal(i).label("axis"), sample.c[f"d_{a}"].label("d"))
        for i, a in enumerate(AXES)
    ]
    return union_all(*selects).cte("pairs")


def _cmm_aggregates(
    session: Session, station_id: int, start: datetime | None, end: datetime | None
) -> Any:
    """Per point: n and per axis the sums of h, c, h^2, c^2, h*c (``cmm_daily`` for whole
    days, ``cmm_results`` for the partial days at either end)."""
    cd, cmm, fp = CmmDaily, CmmResult, FeaturePoint
    days, raw = _segments(start, end)
    sums = ("sh", "sc", "shh", "scc", "shc")
    parts = []
    if days is not None:
        conditions = [fp.station_id == station_id]
        if days[0] is not None:
            conditions.append(cd.day >= days[0])
        if days[1] is not None:
            conditions.append(cd.day < days[1])
        parts.append(
            select(cd.point_id, cd.n, *(getattr(cd, f"{k}_{a}") for k in sums for a in AXES))
            .join(fp, fp.id == cd.point_id)
            .where(*conditions)
        )
    h = {a: getattr(cmm, f"hybrid_{a}") - getattr(fp, f"nominal_{a}") for a in AXES}
    c = {a: getattr(cmm, a) - getattr(fp, f"nominal_{a}") for a in AXES}
    terms = {
        **{f"sh_{a}": h[a] for a in AXES},
        **{f"sc_{a}": c[a] for a in AXES},
        **{f"shh_{a}": h[a] * h[a] for a in AXES},
        **{f"scc_{a}": c[a] * c[a] for a in AXES},
        **{f"shc_{a}": h[a] * c[a] for a in AXES},
    }
    for lo, hi in raw:
        parts.append(
            select(
                cmm.point_id,
                func.count(cmm.id).label("n"),
                *(func.sum(terms[f"{k}_{a}"]).label(f"{k}_{a}") for k in sums for a in AXES),
            )
            .join(fp, fp.id == cmm.point_id)
            .where(fp.station_id == station_id, *time_range(cmm.measured_at, lo, hi))
            .group_by(cmm.point_id)
        )
    return (union_all(*parts) if len(parts) > 1 else parts[0]).subquery("cmm_parts")


@dataclass(frozen=True)
class Correlation:
    per_vector: list[dict[str, Any]]
    deviation_bins: list[dict[str, Any]]
    correlation_bins: list[dict[str, Any]]
    products: int


def correlation(
    session: Session, station_name: str, start: datetime | None, end: datetime | None
) -> Correlation:
    """Hybrid against CMM per vector (mean deviation, Pearson r, Lilliefors) and Table 1."""
    station = get_station(session, station_name)
    check_range(start, end)
    parts = _cmm_aggregates(session, station.id, start, end)
    n = func.sum(parts.c.n)
    columns: list[Any] = [n.label("n")]
    for a in AXES:
        sh, sc = func.sum(parts.c[f"sh_{a}"]), func.sum(parts.c[f"sc_{a}"])
        shh, scc = func.sum(parts.c[f"shh_{a}"]), func.sum(parts.c[f"scc_{a}"])
        shc = func.sum(parts.c[f"shc_{a}"])
        denominator = (n * shh - sh * sh) * (n * scc - sc * sc)
        columns += [
            ((sh - sc) / n).label(f"mean_d_{a}"),
            case((denominator > 0, (n * shc - sh * sc) / func.sqrt(denominator)), else_=None).label(
                f"r_{a}"
            ),
        ]

    pairs = _latest_pairs(session, station.id, start, end)
    vector = (pairs.c.point_id, pairs.c.axis)
    w_n = func.count().over(partition_by=vector)
    w_mean = func.avg(pairs.c.d).over(partition_by=vector)
    w_sq = func.sum(pairs.c.d * pairs.c.d).over(partition_by=vector)
    ranked = select(
        pairs.c.point_id,
        pairs.c.axis,
        pairs.c.d,
        func.row_number().over(partition_by=vector, order_by=pairs.c.d).label("i"),
        w_n.label("n"),
        w_mean.label("mean"),
        _std(w_mean * w_n, w_sq, w_n).label("sd"),
    ).cte("ranked")
    phi = _normal_cdf((ranked.c.d - ranked.c.mean) / ranked.c.sd)
    # D = max(D+, D-) with D+ = max_i (i/n - F(z_i)), D- = max_i (F(z_i) - (i-1)/n): the
    # same maximum as over each row's larger gap, with F evaluated twice a row, not four times.
    sides = (
        select(
            ranked.c.point_id,
            ranked.c.axis,
            func.max(cast(ranked.c.i, Float) / ranked.c.n - phi).label("d_plus"),
            func.max(phi - cast(ranked.c.i - 1, Float) / ranked.c.n).label("d_minus"),
            func.max(ranked.c.n).label("m"),
        )
        .where(ranked.c.sd > 0)
        .group_by(ranked.c.point_id, ranked.c.axis)
        .subquery("sides")
    )
    d_stat = case((sides.c.d_plus > sides.c.d_minus, sides.c.d_plus), else_=sides.c.d_minus)
    lillie = select(sides.c.point_id, sides.c.axis, d_stat, sides.c.m)
    # Apart from the sums: joined, SQLite re-runs the window query for every vector.
    tests = {(point_id, int(axis)): (d, m) for point_id, axis, d, m in session.execute(lillie)}
    fp = FeaturePoint
    query = (
        select(fp.id, fp.name, *columns)
        .select_from(parts)
        .join(fp, fp.id == parts.c.point_id)
        .group_by(fp.id, fp.name, fp.ordinal)
        .order_by(fp.ordinal)
    )
    p_values = lilliefors_p_by_size(tests)
    per_vector = []
    for row in session.execute(query).mappings():
        for i, a in enumerate(AXES):
            d_stat, m = tests.get((row["id"], i), (None, 0))
            p = p_values.get((row["id"], i))
            r = row[f"r_{a}"]
            per_vector.append(
                {
                    "point": row["name"],
                    "axis": a,
                    "n": int(row["n"]),
                    "mean_deviation_mm": float(row[f"mean_d_{a}"]),
                    "correlation": None if r is None else float(r),
                    "lilliefors_n": int(m),
                    "lilliefors_d": None if d_stat is None else float(d_stat),
                    "lilliefors_p": p,
                }
            )
    # Every CMM'd product has all its points measured, so this is the number of products.
    products = max((v["n"] for v in per_vector), default=0)
    deviations = [abs(v["mean_deviation_mm"]) for v in per_vector]
    correlations = [v["correlation"] for v in per_vector if v["correlation"] is not None]
    return Correlation(
        per_vector=per_vector,
        deviation_bins=table_1_bins(deviations, DEVIATION_BINS, deviation_bin, "range_mm"),
        correlation_bins=table_1_bins(correlations, CORRELATION_BINS, correlation_bin, "range"),
        products=int(products or 0),
    )


BUCKETS = ("hour", "day")


def _bucket(session: Session, column: Any, bucket: str) -> ColumnElement[Any]:
    """The bucket of ``column`` as text: ``YYYY-MM-DD`` (day) or ``YYYY-MM-DDTHH:00:00``."""
    if session.get_bind().dialect.name == "sqlite":
        return func.strftime("%Y-%m-%dT%H:00:00" if bucket == "hour" else "%Y-%m-%d", column)
    return func.to_char(
        func.date_trunc(bucket, func.timezone("UTC", column)),
        'YYYY-MM-DD"T"HH24:MI:SS' if bucket == "hour" else "YYYY-MM-DD",
    )


def _buckets(rows: Any, suffix: str) -> list[dict[str, Any]]:
    """Trend rows ``(bucket, n, nok, mean x, y, z)`` as answers; ``suffix`` completes the
    bucket's text into an ISO 8601 UTC time."""
    return [
        {
            "start": f"{b}{suffix}",
            "n": int(count),
            "nok": int(nok),
            "mean_deviation_mm": [float(x), float(y), float(z)],
        }
        for b, count, nok, x, y, z in rows
    ]


def trend(
    session: Session,
    station_name: str,
    point: str,
    start: datetime | None,
    end: datetime | None,
    bucket: str = "day",
) -> list[dict[str, Any]]:
    """Per ``bucket`` (UTC) for one point: n, NOK count, mean deviation per axis."""
    if bucket not in BUCKETS:
        raise InvalidError(f"bucket is one of {BUCKETS}", "bucket")
    station = get_station(session, station_name)
    check_range(start, end)
    point_id = point_of(session, station.id, point).id
    if bucket == "day":
        parts = _aggregates(session, station.id, start, end, point_id, by_day=True)
        n = func.sum(parts.c.n)
        query = (
            select(
                parts.c.day, n, func.sum(parts.c.nok),
                *(func.sum(parts.c[f"s_{a}"]) / n for a in AXES),
            )
            .group_by(parts.c.day)
            .order_by(parts.c.day)
        )  # fmt: skip
        return _buckets(session.execute(query), "T00:00:00Z")
    pm = PointMeasurement
    when = _bucket(session, pm.measured_at, bucket).label("bucket")
    query = (
        select(
            when,
            func.count(pm.id),
            func.sum(case((pm.ok.is_(False), 1), else_=0)),
            *(func.avg(getattr(pm, f"dev_{a}")) for a in AXES),
        )
        .where(pm.point_id == point_id, *time_range(pm.measured_at, start, end))
        .group_by(when)
        .order_by(when)
    )
    return _buckets(session.execute(query), "Z")
