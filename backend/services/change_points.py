"""Has a sensor moved? The change-point test of :mod:`backend.engine.change_point` per
sensor, on the station's stored products.

Per sensor the store gives, per product in production order (``measured_at``, then id),
the mean over the sensor's points of their position in the **robot base frame**
(``base_*``, mm): the point as the sensor's calibration in force placed it, before the
3-2-1 frame. A knocked sensor moves its own points there and no other sensor's; in the
work frame a knocked sensor that measures a locating point (S01-S03 of the paper's cell)
would move the frame, and so every other sensor's points, and the Eq. 25 offsets would
move them all at once. The test compares each product with the sensor's own reference
window, so the nominal, which is the same for every product, drops out: what is tested
is the deviation of the points from their baseline.

Only the products judged under the sensor's calibration in force count, from the first
product after the last change of its ``calibration_id`` (a recalibration, or a rollback,
is a known change and restarts the baseline, never an alarm). The database averages the
points per product (one row per product comes into Python), and the engine's closed-form
CUSUM runs over them.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.engine.change_point import (
    CHANGED,
    DEFAULT_PARAMS,
    NOT_ENOUGH,
    CusumParams,
    SensorCusum,
    sensor_cusum,
)
from backend.engine.frames import AXES
from backend.services.errors import InvalidError
from backend.services.stations import get_station, sensors_of
from backend.services.times import utc
from db.models import FeaturePoint, PointMeasurement, Product

#: By default, the latest products of each sensor's CUSUM series the answer carries.
SERIES_PRODUCTS = 300


@dataclass(frozen=True)
class ProductRef:
    """A stored product: its id, serial and when it was measured (UTC)."""

    id: int
    serial: str
    measured_at: datetime


@dataclass(frozen=True)
class SensorChange:
    """One sensor's test.

    Attributes
    ----------
    sensor, kind : str
    status : str
        ``"in control"``, ``"changed"`` or ``"not enough products"``.
    calibration_id : int or None
        The calibration its tested products were judged with (none: no products).
    products : int
        How many products were tested (since that calibration came in).
    first : ProductRef or None
        The first of them.
    changed_from : ProductRef or None
        The estimated first product of the change (a ``"changed"`` sensor).
    alarm_at : ProductRef or None
        The product at which the test crossed its limit.
    axis : str or None
        The axis (``x``, ``y``, ``z``, base frame) whose sum crossed first.
    shift_mm : list of float or None
        Mean shift of the sensor's points since ``changed_from``, per axis, base frame, mm.
    series_start : int
        Index among the tested products of the first value of ``upper`` and ``lower``.
    upper, lower : list of list of float
        ``C+`` and ``C-`` per product and axis (x, y, z), the latest
        ``series`` (default :data:`SERIES_PRODUCTS`) past the reference window.
    """

    sensor: str
    kind: str
    status: str
    calibration_id: int | None
    products: int
    first: ProductRef | None
    changed_from: ProductRef | None
    alarm_at: ProductRef | None
    axis: str | None
    shift_mm: list[float] | None
    series_start: int
    upper: list[list[float]]
    lower: list[list[float]]

    def as_json(self) -> dict[str, Any]:
        out = dict(self.__dict__)
        for name in ("first", "changed_from", "alarm_at"):
            ref = out[name]
            out[name] = None if ref is None else dict(ref.__dict__)
        return out


def limits(params: CusumParams = DEFAULT_PARAMS) -> dict[str, float | int]:
    """The test's settings, as the answer gives them."""
    return {
        "k": params.k,
        "h": params.h,
        "reference_products": params.reference_products,
        "lag_products": params.lag_products,
        "arl0_products": params.arl0,
    }


def _sensor_rows(
    session: Session, sensor_id: int, points: int
) -> tuple[list[int], int | None, np.ndarray]:
    """Per product of the sensor's calibration in force (production order): product ids,
    that calibration's id, and the mean base-frame position of the sensor's points (n, 3).

    A product without every point of the sensor (none is stored so) is left out.
    """
    pm, fp = PointMeasurement, FeaturePoint
    first_point = session.scalar(select(func.min(fp.id)).where(fp.sensor_id == sensor_id))
    latest = session.execute(
        select(pm.calibration_id, pm.measured_at)
        .where(pm.point_id == first_point)
        .order_by(pm.measured_at.desc(), pm.product_id.desc())
        .limit(1)
    ).first()
    if latest is None:
        return [], None, np.empty((0, 3))
    calibration_id = int(latest[0])
    changed_at = session.scalar(
        select(func.max(pm.measured_at)).where(
            pm.point_id == first_point, pm.calibration_id != calibration_id
        )
    )
    conditions = [fp.sensor_id == sensor_id, pm.calibration_id == calibration_id]
    if changed_at is not None:
        conditions.append(pm.measured_at > changed_at)
    rows = session.execute(
        select(
            pm.product_id,
            func.avg(pm.base_x),
            func.avg(pm.base_y),
            func.avg(pm.base_z),
        )
        .join(fp, fp.id == pm.point_id)
        .where(*conditions)
        .group_by(pm.product_id)
        .having(func.count() == points)
        .order_by(func.min(pm.measured_at), pm.product_id)
    ).all()
    ids = [int(r[0]) for r in rows]
    values = np.array([r[1:] for r in rows], dtype=float).reshape(-1, 3)
    return ids, calibration_id, values


def _refs(session: Session, ids: set[int]) -> dict[int, ProductRef]:
    if not ids:
        return {}
    rows = session.execute(
        select(Product.id, Product.serial, Product.measured_at).where(Product.id.in_(ids))
    ).all()
    return {int(i): ProductRef(int(i), s, utc(m)) for i, s, m in rows}


def _series(result: SensorCusum, start: int) -> tuple[list[list[float]], list[list[float]]]:
    return (
        [[round(float(v), 4) for v in row] for row in result.upper[start:]],
        [[round(float(v), 4) for v in row] for row in result.lower[start:]],
    )


def change_points(
    session: Session,
    station_id: int,
    params: CusumParams = DEFAULT_PARAMS,
    series: int = SERIES_PRODUCTS,
) -> list[SensorChange]:
    """The change-point test of every sensor of the station, in the station's sensor order;
    each with the latest ``series`` values of its sums.

    Raises
    ------
    InvalidError
        The engine refuses ``params`` (the field it names).
    """
    answers = []
    for sensor in sensors_of(session, station_id):
        points = session.scalar(
            select(func.count(FeaturePoint.id)).where(FeaturePoint.sensor_id == sensor.id)
        )
        if not points:
            continue
        ids, calibration_id, values = _sensor_rows(session, sensor.id, int(points))
        try:
            result = sensor_cusum(values.reshape(-1, 1, 3), params)
        except ValueError as exc:
            field = getattr(exc, "field", "params")
            raise InvalidError(str(exc), field) from exc
        tested = max(len(ids) - params.reference_products, 0)
        start = len(ids) - min(tested, series)
        upper, lower = _series(result, start)
        changed = result.status == CHANGED
        assert not changed or (result.change_index is not None and result.alarm_index is not None)
        wanted = {ids[0]} if ids else set()
        if changed:
            wanted |= {ids[result.change_index or 0], ids[result.alarm_index or 0]}
        refs = _refs(session, wanted)
        answers.append(
            SensorChange(
                sensor=sensor.name,
                kind=sensor.kind,
                status=result.status if ids else NOT_ENOUGH,
                calibration_id=calibration_id,
                products=len(ids),
                first=refs[ids[0]] if ids else None,
                changed_from=refs[ids[result.change_index or 0]] if changed else None,
                alarm_at=refs[ids[result.alarm_index or 0]] if changed else None,
                axis=AXES[result.axis or 0] if changed else None,
                shift_mm=None
                if result.shift_mm is None
                else [round(float(v), 4) for v in result.shift_mm],
                series_start=start,
                upper=upper,
                lower=lower,
            )
        )
    return answers


def station_change_points(
    session: Session,
    station_name: str,
    params: CusumParams = DEFAULT_PARAMS,
    series: int = SERIES_PRODUCTS,
) -> dict[str, Any]:
    """:func:`change_points` of the station named ``station_name`` (not found: 404), as the
    REST answer: the sensors, how many have changed, and the test's limits."""
    station = get_station(session, station_name)
    sensors = change_points(session, station.id, params, series)
    return {
        "station": station.name,
        "sensors": [s.as_json() for s in sensors],
        "changed": [s.sensor for s in sensors if s.status == CHANGED],
        "limits": limits(params),
    }
