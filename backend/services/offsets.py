"""Offset sets: per-point CMM offsets from chosen products (Eq. 24), and their activation.

The hybrid values of Eq. 24 are the uncompensated work-frame values (``work_*``), so an
offset set never depends on the one in force when its products were measured. Every
chosen product needs a CMM result for every point. Activation is audited like a
calibration's; the active set compensates products from then on (Eq. 25).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.engine.compensation import offsets_from_products
from backend.services.errors import ConflictError, InvalidError
from backend.services.rows import get_row
from backend.services.stations import get_station, points_of
from db.models import (
    ActivationEvent,
    ActiveOffsetSet,
    CmmResult,
    OffsetSet,
    OffsetValue,
    PointMeasurement,
    Product,
)


def _products(
    session: Session, station_id: int, serials: Sequence[str], product_ids: Sequence[int]
) -> list[int]:
    chosen: list[int] = []
    for i, product_id in enumerate(product_ids):
        product = session.get(Product, product_id)
        if product is None or product.station_id != station_id:
            raise InvalidError(f"no product {product_id} on this station", f"product_ids[{i}]")
        chosen.append(product.id)
    for i, serial in enumerate(serials):
        found = session.scalar(
            select(Product.id)
            .where(Product.station_id == station_id, Product.serial == serial)
            .order_by(Product.cycle.desc())
            .limit(1)
        )
        if found is None:
            raise InvalidError(f"no product {serial!r} on this station", f"serials[{i}]")
        chosen.append(found)
    if not chosen:
        raise InvalidError("choose at least one product", "product_ids")
    if len(set(chosen)) != len(chosen):
        raise InvalidError("a product is chosen twice", "product_ids")
    return chosen


def compute_offset_set(
    session: Session,
    station_name: str,
    who: str,
    serials: Sequence[str] = (),
    product_ids: Sequence[int] = (),
    note: str = "",
) -> OffsetSet:
    """A new (inactive) offset set from the chosen products' hybrid and CMM values."""
    station = get_station(session, station_name)
    chosen = _products(session, station.id, serials, product_ids)
    points = points_of(session, station.id)
    column = {p.id: k for k, p in enumerate(points)}
    row = {pid: i for i, pid in enumerate(chosen)}
    hybrid = np.full((len(chosen), len(points), 3), np.nan)
    cmm = np.full_like(hybrid, np.nan)
    pairs = session.execute(
        select(
            PointMeasurement.product_id,
            PointMeasurement.point_id,
            PointMeasurement.work_x,
            PointMeasurement.work_y,
            PointMeasurement.work_z,
            CmmResult.x,
            CmmResult.y,
            CmmResult.z,
        )
        .join(
            CmmResult,
            (CmmResult.product_id == PointMeasurement.product_id)
            & (CmmResult.point_id == PointMeasurement.point_id),
        )
        .where(PointMeasurement.product_id.in_(chosen))
    )
    for product_id, point_id, hx, hy, hz, cx, cy, cz in pairs:
        hybrid[row[product_id], column[point_id]] = (hx, hy, hz)
        cmm[row[product_id], column[point_id]] = (cx, cy, cz)
    lacking = np.isnan(cmm[:, :, 0])
    if lacking.any():
        i, k = (int(v) for v in np.argwhere(lacking)[0])
        product = session.get(Product, chosen[i])
        serial = product.serial if product is not None else "?"
        raise InvalidError(
            f"product {serial!r} has no CMM result for point {points[k].name!r}",
            "product_ids" if i < len(product_ids) else "serials",
        )
    offsets = offsets_from_products(hybrid, cmm)
    offset_set = OffsetSet(station_id=station.id, product_ids=chosen, note=note, created_by=who)
    session.add(offset_set)
    session.flush()
    session.add_all(
        OffsetValue(
            offset_set_id=offset_set.id,
            point_id=p.id,
            dx=float(offsets[k, 0]),
            dy=float(offsets[k, 1]),
            dz=float(offsets[k, 2]),
        )
        for k, p in enumerate(points)
    )
    session.flush()
    return offset_set


def get_offset_set(session: Session, offset_set_id: int) -> OffsetSet:
    return get_row(session, OffsetSet, offset_set_id, "offset set", "offset_set_id")


def offset_values(session: Session, offset_set: OffsetSet) -> dict[str, tuple[float, float, float]]:
    """``{point name: (dx, dy, dz)}`` in the station's point order, mm."""
    points = points_of(session, offset_set.station_id)
    values = {
        v.point_id: (v.dx, v.dy, v.dz)
        for v in session.scalars(
            select(OffsetValue).where(OffsetValue.offset_set_id == offset_set.id)
        )
    }
    return {p.name: values[p.id] for p in points if p.id in values}


def active_offset_set_id(session: Session, station_id: int) -> int | None:
    return session.scalar(
        select(ActiveOffsetSet.offset_set_id).where(ActiveOffsetSet.station_id == station_id)
    )


def activate_offset_set(
    session: Session, offset_set_id: int, who: str, why: str
) -> ActivationEvent:
    """Put an offset set in force for its station (audited)."""
    if not why.strip():
        raise InvalidError("say why the offset set is put in force", "why")
    offset_set = get_offset_set(session, offset_set_id)
    row = session.get(ActiveOffsetSet, offset_set.station_id)
    previous = row.offset_set_id if row is not None else None
    if previous == offset_set.id:
        raise ConflictError(f"offset set {offset_set.id} is already active", "offset_set_id")
    if row is None:
        session.add(ActiveOffsetSet(station_id=offset_set.station_id, offset_set_id=offset_set.id))
    else:
        row.offset_set_id = offset_set.id
    event = ActivationEvent(
        station_id=offset_set.station_id,
        subject="offset_set",
        action="activate",
        activated_id=offset_set.id,
        previous_id=previous,
        who=who,
        why=why,
    )
    session.add(event)
    session.flush()
    return event


def list_offset_sets(session: Session, station_name: str) -> tuple[list[OffsetSet], int | None]:
    station = get_station(session, station_name)
    sets = session.scalars(
        select(OffsetSet).where(OffsetSet.station_id == station.id).order_by(OffsetSet.id)
    )
    return list(sets), active_offset_set_id(session, station.id)
