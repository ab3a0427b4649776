"""The line's SPC alarms: the station's run rules (:mod:`backend.engine.run_rules`, chosen
in the station YAML's ``spc:``) on every point and axis's individuals chart over the
latest products.

Per point and axis the chart is the one the dashboard draws (``dashboard_views.individuals``):
the deviation per product in production order (``measured_at``, then id), its centre line
the mean, its sigma the moving-range one, ``MR / d2`` (``d2 = 1.128``), both over the same
products. A vector the 3-2-1 frame fixes by construction (the locating points' datum axes:
their deviation is the same for every product, moving range below :data:`DATUM_MR_MM`)
has no chart: it is a datum, not a measured variable, and is listed as one.

The products read are the latest ``window`` of the time range (the station's
``spc.window_products`` unless asked otherwise): one query over the products index and
their point rows, so the answer's cost does not grow with the store.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.engine.change_point import D2
from backend.engine.frames import AXES
from backend.engine.run_rules import DESCRIPTIONS, alarms
from backend.services.dashboards import DATUM_SPREAD_MM
from backend.services.stations import get_station
from backend.services.times import time_range, utc
from backend.station.config import station_from_dict
from db.models import FeaturePoint, PointMeasurement, Product

#: A vector whose mean moving range is below this (mm) does not vary: a datum of the frame.
DATUM_MR_MM = DATUM_SPREAD_MM


def sigma_of(moving_range_mm: float | None) -> float | None:
    """The individuals chart's sigma ``MR / d2`` of a mean moving range; ``None`` for a
    datum, or without a moving range (fewer than 2 products)."""
    if moving_range_mm is None or moving_range_mm < DATUM_MR_MM:
        return None
    return moving_range_mm / D2


def chart_sigma(deviation_mm: np.ndarray) -> float | None:
    """:func:`sigma_of` the series' mean moving range."""
    if len(deviation_mm) < 2:
        return None
    return sigma_of(float(np.mean(np.abs(np.diff(deviation_mm)))))


def station_alarms(
    session: Session,
    station_name: str,
    start: datetime | None,
    end: datetime | None,
    window: int | None = None,
) -> dict[str, Any]:
    """Every run-rule alarm on the station's charts over the latest ``window`` products of
    ``[start, end)``, newest first; the rules applied and the datums left out."""
    station = get_station(session, station_name)
    config = station_from_dict(station.config).spc
    window = config.window_products if window is None else window
    latest = (
        select(Product.id, Product.serial, Product.measured_at)
        .where(Product.station_id == station.id, *time_range(Product.measured_at, start, end))
        .order_by(Product.measured_at.desc(), Product.id.desc())
        .limit(window)
        .subquery("latest")
    )
    pm = PointMeasurement
    rows = session.execute(
        select(
            latest.c.id,
            latest.c.serial,
            latest.c.measured_at,
            pm.point_id,
            pm.dev_x,
            pm.dev_y,
            pm.dev_z,
        )
        .join(pm, pm.product_id == latest.c.id)
        .order_by(latest.c.measured_at, latest.c.id)
    ).all()
    points = {
        p.id: p.name
        for p in session.scalars(select(FeaturePoint).where(FeaturePoint.station_id == station.id))
    }
    products: list[tuple[int, str, datetime]] = []
    index: dict[int, int] = {}
    for r in rows:
        if r[0] not in index:
            index[r[0]] = len(products)
            products.append((r[0], r[1], r[2]))
    series: dict[tuple[str, str], list[tuple[int, float]]] = {}
    for r in rows:
        for a, axis in enumerate(AXES):
            series.setdefault((points[r[3]], axis), []).append((index[r[0]], float(r[4 + a])))
    found: list[dict[str, Any]] = []
    datums: list[dict[str, str]] = []
    for (point, axis), values in sorted(series.items()):
        at = [i for i, _ in values]
        deviation = np.array([d for _, d in values])
        sigma = chart_sigma(deviation)
        if sigma is None:
            if len(deviation) >= 2:
                datums.append({"point": point, "axis": axis})
            continue
        centre = float(np.mean(deviation))
        for alarm in alarms(deviation, centre, sigma, config.rules):
            first, last = products[at[alarm.first]], products[at[alarm.last]]
            found.append(
                {
                    "point": point,
                    "axis": axis,
                    "rule": alarm.rule,
                    "description": DESCRIPTIONS[alarm.rule],
                    "first_serial": first[1],
                    "last_serial": last[1],
                    "first_measured_at": utc(first[2]),
                    "last_measured_at": utc(last[2]),
                    "points": alarm.last - alarm.first + 1,
                    "centre_mm": centre,
                    "sigma_mm": sigma,
                }
            )
    found.sort(key=lambda a: (a["last_measured_at"], a["point"], a["axis"]), reverse=True)
    return {
        "station": station.name,
        "rules": list(config.rules),
        "window_products": window,
        "products": len(products),
        "alarms": found,
        "datums": datums,
    }
