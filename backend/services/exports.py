"""Exports of a product range: CSV (every stored value) and Q-DAS DFQ (AQDEF K-fields).

The DFQ file has one characteristic per point and axis (``K2002/n`` ``P01.x``) with its
nominal (``K2101``) and tolerance limits (``K2110``/``K2111``); each product is a value
set of compensated values (``K0001/n``), its time (``K0004``, ``dd.mm.yyyy/HH:MM:SS``
UTC), serial (``K0014``) and cycle (``K0006``), as :mod:`backend.services.cmm` reads back.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator
from datetime import datetime

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.engine.frames import AXES
from backend.services.errors import InvalidError
from backend.services.stations import get_station, points_of
from backend.services.times import time_range, utc
from db.models import FeaturePoint, PointMeasurement, Product

MAX_PRODUCTS = 10_000
CSV_COLUMNS = [
    "product_id", "serial", "cycle", "measured_at", "point", "ok",
    *(f"{kind}_{a}_mm" for kind in ("raw", "base", "work", "comp", "dev") for a in AXES),
]  # fmt: skip


def _rows(
    session: Session, station_name: str, start: datetime | None, end: datetime | None
) -> Iterator[tuple[Product, list[tuple[PointMeasurement, FeaturePoint]]]]:
    station = get_station(session, station_name)
    conditions = [Product.station_id == station.id, *time_range(Product.measured_at, start, end)]
    count = session.scalar(select(func.count(Product.id)).where(*conditions)) or 0
    if count > MAX_PRODUCTS:
        raise InvalidError(
            f"{count} products in range; export at most {MAX_PRODUCTS} at a time", "end"
        )
    products = session.scalars(
        select(Product).where(*conditions).order_by(Product.measured_at, Product.id)
    ).all()
    for product in products:
        points = session.execute(
            select(PointMeasurement, FeaturePoint)
            .join(FeaturePoint, FeaturePoint.id == PointMeasurement.point_id)
            .where(PointMeasurement.product_id == product.id)
            .order_by(FeaturePoint.ordinal)
        ).all()
        yield product, [(pm, fp) for pm, fp in points]


def export_csv(
    session: Session, station_name: str, start: datetime | None, end: datetime | None
) -> str:
    """One row per product and point: raw, base, work, compensated, deviation (mm), OK."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for product, points in _rows(session, station_name, start, end):
        for pm, fp in points:
            writer.writerow(
                [
                    product.id, product.serial, product.cycle,
                    utc(product.measured_at).isoformat(), fp.name, int(pm.ok),
                    *(repr(getattr(pm, f"{kind}_{a}"))
                      for kind in ("raw", "base", "work", "comp", "dev") for a in AXES),
                ]
            )  # fmt: skip
    return out.getvalue()


def export_dfq(
    session: Session, station_name: str, start: datetime | None, end: datetime | None
) -> str:
    """The range as a Q-DAS DFQ file of compensated values."""
    station = get_station(session, station_name)
    points = points_of(session, station.id)
    lines = [f"K0100 {len(points) * 3}", f"K1001 {station.name}", f"K1002 {station.name} panel"]
    n = 0
    for p in points:
        for a in AXES:
            n += 1
            nominal, tol = getattr(p, f"nominal_{a}"), getattr(p, f"tol_{a}")
            lines += [
                f"K2001/{n} {n}",
                f"K2002/{n} {p.name}.{a}",
                f"K2101/{n} {nominal!r}",
                f"K2110/{n} {nominal - tol!r}",
                f"K2111/{n} {nominal + tol!r}",
            ]
    for product, measured in _rows(session, station_name, start, end):
        when = utc(product.measured_at).strftime("%d.%m.%Y/%H:%M:%S")
        n = 0
        by_point = {fp.id: pm for pm, fp in measured}
        for p in points:
            pm = by_point[p.id]
            for a in AXES:
                n += 1
                lines += [f"K0001/{n} {getattr(pm, f'comp_{a}')!r}", f"K0004/{n} {when}"]
        lines += [f"K0006 {product.cycle}", f"K0014 {product.serial}"]
    return "\n".join(lines) + "\n"
