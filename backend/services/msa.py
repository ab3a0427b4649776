"""Measurement system analysis over stored products (AIAG MSA; the engine's
:mod:`backend.engine.msa`).

A study names its products, and is computed per feature point and axis from the values
the station reported for them: the compensated work-frame values (``comp_*``, Eq. 25),
what the line and the dashboards read. Products are write-once, so the result is computed
when the study is created and stored (:class:`~db.models.MsaStudy`).

- **Type 1** (``study="type1"``): one master part measured n >= 25 times, named by its
  ``serial`` (every cycle of it, in cycle order) or by ``product_ids``; its reference per
  point ``reference_mm = {name: [x, y, z]}`` (work frame, from a better gauge: the CMM).
- **Gauge R&R** (``study="grr"``): p >= 2 parts x r >= 2 repeats, balanced, named by
  ``serials`` (each part's every cycle) or ``product_ids`` (one list per part).

The tolerance of a vector is the whole width ``2 x`` the point's +/- tolerance on that
axis, unless the study gives one ``tolerance_mm`` for all. The 3-2-1 locating points'
fixed axes (A: y, z; B: x, y, z; C: z, ``engine.workpiece.RPS_321``) are datums: equal to
their nominal by construction, so no measurement of them to analyse; they are listed with
``datum: true`` and no verdict. A vector the engine refuses (its values do not vary: the
gauge's resolution) is listed with its reason and no verdict. The vectors are stored worst
first: R&R by %GRR of tolerance, highest first; Type 1 by min(Cg, Cgk), lowest first.
The study's ``verdict`` is its worst vector's.

Every function takes a session and names, no HTTP: the REST routes and ``hvi sim line
--study`` call the same ones.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.engine.errors import InputError
from backend.engine.frames import AXES
from backend.engine.msa import (
    MIN_PARTS,
    MIN_REPEATS,
    MIN_TYPE1_VALUES,
    check_tolerance,
    gauge_rr,
    type1_study,
)
from backend.engine.workpiece import RPS_321
from backend.services.errors import InvalidError, NotFoundError
from backend.services.stations import get_station, points_of
from db.models import FeaturePoint, MsaStudy, PointMeasurement, Product

STUDIES = ("type1", "grr")
#: Verdicts from the worst: R&R (AIAG bands) and Type 1.
GRR_VERDICTS = ("unacceptable", "conditional", "acceptable")
TYPE1_VERDICTS = ("not capable", "capable")
#: Most products one study reads.
MAX_PRODUCTS = 2000


def _by_serial(session: Session, station_id: int, serial: str, field: str) -> list[int]:
    """Every product of ``serial`` on the station, in cycle order; refused if none."""
    ids = list(
        session.scalars(
            select(Product.id)
            .where(Product.station_id == station_id, Product.serial == serial)
            .order_by(Product.cycle, Product.id)
        )
    )
    if not ids:
        raise InvalidError(f"no product {serial!r} on this station", field)
    return ids


def _check_ids(
    session: Session, station_id: int, ids: Sequence[Any], fields: Sequence[str]
) -> None:
    """Refuse a product id that is not one, a product of another station (or none), and a
    product named twice."""
    for product_id, field in zip(ids, fields, strict=True):
        if isinstance(product_id, bool) or not isinstance(product_id, int):
            raise InvalidError("a product id is an integer", field)
    found = dict(
        session.execute(
            select(Product.id, Product.station_id).where(Product.id.in_(list(ids)))
        ).all()
    )
    seen: set[int] = set()
    for product_id, field in zip(ids, fields, strict=True):
        if found.get(product_id) != station_id:
            raise InvalidError(f"no product {product_id} on this station", field)
        if product_id in seen:
            raise InvalidError(f"product {product_id} is named twice", field)
        seen.add(product_id)


def _type1_products(
    session: Session, station_id: int, serial: str | None, product_ids: Sequence[int] | None
) -> tuple[list[int], str]:
    if (serial is None) == (product_ids is None):
        raise InvalidError("name the master part by serial or by product_ids (one)", "serial")
    if serial is not None:
        ids, field = _by_serial(session, station_id, serial, "serial"), "serial"
    else:
        assert product_ids is not None
        ids, field = list(product_ids), "product_ids"
        _check_ids(session, station_id, ids, [f"product_ids[{i}]" for i in range(len(ids))])
    if len(ids) < MIN_TYPE1_VALUES:
        raise InvalidError(
            f"{len(ids)} measurement(s) of the master part: a Type-1 study needs at least "
            f"{MIN_TYPE1_VALUES}",
            field,
        )
    return ids, field


def _grr_products(
    session: Session,
    station_id: int,
    serials: Sequence[str] | None,
    product_ids: Sequence[Sequence[int]] | None,
) -> tuple[list[list[int]], str]:
    if (serials is None) == (product_ids is None):
        raise InvalidError("name the parts by serials or by product_ids (one)", "serials")
    if serials is not None:
        field = "serials"
        if len(set(serials)) != len(serials):
            raise InvalidError("a part is named twice", field)
        rows = [_by_serial(session, station_id, s, f"serials[{i}]") for i, s in enumerate(serials)]
        where = [f"serials[{i}]" for i in range(len(rows))]
    else:
        field = "product_ids"
        for i, part in enumerate(product_ids or ()):
            if not isinstance(part, (list, tuple)):
                raise InvalidError(
                    "a gauge R&R's product_ids are one list per part (its repeats)",
                    f"product_ids[{i}]",
                )
        rows = [list(r) for r in product_ids or ()]
        where = [f"product_ids[{i}]" for i in range(len(rows))]
        _check_ids(
            session,
            station_id,
            [pid for row in rows for pid in row],
            [f"product_ids[{i}][{j}]" for i, row in enumerate(rows) for j in range(len(row))],
        )
    if len(rows) < MIN_PARTS:
        raise InvalidError(f"{len(rows)} part(s): a gauge R&R needs at least {MIN_PARTS}", field)
    for i, row in enumerate(rows):
        if len(row) != len(rows[0]):
            raise InvalidError(
                f"part {i} has {len(row)} measurements, part 0 has {len(rows[0])}: the "
                "study must be balanced",
                where[i],
            )
    if len(rows[0]) < MIN_REPEATS:
        raise InvalidError(
            f"{len(rows[0])} measurement(s) a part: a gauge R&R needs at least {MIN_REPEATS}",
            where[0],
        )
    return rows, field


def _points(session: Session, station_id: int, names: Sequence[str] | None) -> list[FeaturePoint]:
    every = points_of(session, station_id)
    if names is None:
        return every
    by_name = {p.name: p for p in every}
    chosen = []
    for i, name in enumerate(names):
        if name not in by_name:
            raise InvalidError(f"no point {name!r} on this station", f"points[{i}]")
        chosen.append(by_name[name])
    if not chosen or len({p.name for p in chosen}) != len(chosen):
        raise InvalidError("choose each point once, at least one", "points")
    return chosen


def _values(
    session: Session, product_ids: Sequence[int], points: Sequence[FeaturePoint], field: str
) -> np.ndarray:
    """The products' compensated work values, (n, P, 3) mm; a product missing a point is
    refused naming it."""
    row = {pid: i for i, pid in enumerate(product_ids)}
    column = {p.id: k for k, p in enumerate(points)}
    values = np.full((len(product_ids), len(points), 3), np.nan)
    for chunk in range(0, len(product_ids), 500):
        ids = list(product_ids[chunk : chunk + 500])
        found = session.execute(
            select(
                PointMeasurement.product_id,
                PointMeasurement.point_id,
                PointMeasurement.comp_x,
                PointMeasurement.comp_y,
                PointMeasurement.comp_z,
            ).where(
                PointMeasurement.product_id.in_(ids),
                PointMeasurement.point_id.in_(list(column)),
            )
        )
        for product_id, point_id, x, y, z in found:
            values[row[product_id], column[point_id]] = (x, y, z)
    missing = np.argwhere(np.isnan(values[:, :, 0]))
    if len(missing):
        i, k = missing[0]
        raise InvalidError(
            f"product {product_ids[i]} has no value of point {points[k].name}", field
        )
    return values


def _datum_axes(point: FeaturePoint) -> str:
    return RPS_321.get(point.rps_role or "", "")


def _tolerance(point: FeaturePoint, axis: int, given: float | None) -> float:
    if given is not None:
        return given
    return 2.0 * float((point.tol_x, point.tol_y, point.tol_z)[axis])


def _vectors(
    study: str,
    values: np.ndarray,
    points: Sequence[FeaturePoint],
    tolerance_mm: float | None,
    reference_mm: Mapping[str, Sequence[float]] | None,
    parts: int,
) -> list[dict[str, Any]]:
    """One entry per point and axis; ``values`` (n, P, 3), the R&R's n = parts x repeats
    part after part."""
    out = []
    for k, point in enumerate(points):
        for a, axis in enumerate(AXES):
            entry: dict[str, Any] = {
                "point": point.name,
                "axis": axis,
                "tolerance_mm": _tolerance(point, a, tolerance_mm),
                "datum": axis in _datum_axes(point),
                "verdict": None,
                "reason": "",
            }
            if entry["datum"]:
                entry["reason"] = (
                    f"locating point {point.rps_role}: {axis} is fixed by the 3-2-1 frame"
                )
                out.append(entry)
                continue
            series = values[:, k, a]
            try:
                if study == "type1":
                    assert reference_mm is not None
                    t1 = type1_study(
                        series, float(reference_mm[point.name][a]), entry["tolerance_mm"]
                    ).as_contract()
                    t1.pop("study")
                    entry |= t1
                    entry["verdict"] = TYPE1_VERDICTS[int(t1["capable"])]
                else:
                    grr = gauge_rr(series.reshape(parts, -1), entry["tolerance_mm"]).as_contract()
                    grr.pop("study")
                    entry |= grr
            except InputError as exc:
                entry["reason"] = exc.message
            out.append(entry)
    return out


def _worst_first(study: str, vectors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    def key(v: dict[str, Any]) -> tuple[int, float]:
        if v["verdict"] is None:
            return (1 if v["datum"] else 0) + 1, 0.0
        if study == "grr":
            return 0, -float(v["grr_percent_tolerance"])
        return 0, min(float(v["cg"]), float(v["cgk"]))

    return sorted(vectors, key=key)


def create_study(
    session: Session,
    station_name: str,
    who: str,
    study: str,
    *,
    serial: str | None = None,
    serials: Sequence[str] | None = None,
    product_ids: Sequence[Any] | None = None,
    reference_mm: Mapping[str, Sequence[float]] | None = None,
    tolerance_mm: float | None = None,
    points: Sequence[str] | None = None,
    note: str = "",
) -> MsaStudy:
    """Compute and store a study over the station's products (module docstring).

    Raises
    ------
    InvalidError
        Naming the field: unknown study, products or points, too few products or parts, an
        unbalanced R&R, a missing reference, a tolerance <= 0, a product without a
        value of a studied point, a study in which no point and axis could be analysed.
    """
    station = get_station(session, station_name)
    if study not in STUDIES:
        raise InvalidError(f"unknown study {study!r}; use 'type1' or 'grr'", "study")
    if tolerance_mm is not None:
        try:
            tolerance_mm = check_tolerance(tolerance_mm)
        except InputError as exc:
            raise InvalidError(exc.message, exc.field) from exc
    chosen = _points(session, station.id, points)
    stored_ids: list[Any]
    if study == "type1":
        flat, field = _type1_products(
            session, station.id, serial, None if product_ids is None else list(product_ids)
        )
        stored_ids, parts = flat, 1
        if reference_mm is None:
            raise InvalidError(
                "a Type-1 study needs the master part's reference of each point", "reference_mm"
            )
        names = {p.name for p in chosen}
        for name in reference_mm:
            if name not in names:
                raise InvalidError(f"no point {name!r} in this study", f"reference_mm.{name}")
        for point in chosen:
            if _datum_axes(point) != "xyz" and point.name not in reference_mm:
                raise InvalidError(
                    f"no reference for point {point.name}", f"reference_mm.{point.name}"
                )
        for name, value in reference_mm.items():
            if len(value) != 3 or not all(np.isfinite(np.asarray(value, dtype=float))):
                raise InvalidError("a reference is [x, y, z], finite mm", f"reference_mm.{name}")
        reference = {k: [float(c) for c in v] for k, v in reference_mm.items()}
    else:
        rows, field = _grr_products(session, station.id, serials, product_ids)
        stored_ids, parts = rows, len(rows)
        flat = [pid for row in rows for pid in row]
        reference = None
    if len(flat) > MAX_PRODUCTS:
        raise InvalidError(f"{len(flat)} products: a study reads at most {MAX_PRODUCTS}", field)
    values = _values(session, flat, chosen, field)
    vectors = _worst_first(study, _vectors(study, values, chosen, tolerance_mm, reference, parts))
    judged = [v["verdict"] for v in vectors if v["verdict"] is not None]
    if not judged:
        reasons = {v["reason"] for v in vectors}
        raise InvalidError(
            f"no point and axis could be analysed ({'; '.join(sorted(reasons))})", field
        )
    order = GRR_VERDICTS if study == "grr" else TYPE1_VERDICTS
    row = MsaStudy(
        station_id=station.id,
        study=study,
        product_ids=stored_ids,
        reference_mm=reference,
        tolerance_mm=tolerance_mm,
        result=vectors,
        verdict=min(judged, key=order.index),
        note=note,
        created_by=who,
    )
    session.add(row)
    session.flush()
    return row


def get_study(session: Session, station_name: str, study_id: int) -> MsaStudy:
    """Study ``study_id`` of the station (404 naming ``msa_study`` if none, or another
    station's)."""
    station = get_station(session, station_name)
    row = session.get(MsaStudy, study_id)
    if row is None or row.station_id != station.id:
        raise NotFoundError(f"no MSA study {study_id} of station {station_name!r}", "msa_study")
    return row


def studies_of(session: Session, station_name: str, limit: int = 100) -> list[MsaStudy]:
    """The station's last ``limit`` studies, newest first."""
    station = get_station(session, station_name)
    return list(
        session.scalars(
            select(MsaStudy)
            .where(MsaStudy.station_id == station.id)
            .order_by(MsaStudy.id.desc())
            .limit(limit)
        )
    )


def counts(row: MsaStudy) -> dict[str, int]:
    """How many vectors have each verdict; ``datum`` and ``not analysed`` beside them."""
    order = GRR_VERDICTS if row.study == "grr" else TYPE1_VERDICTS
    out = dict.fromkeys([*order, "datum", "not analysed"], 0)
    for v in row.result:
        if v["verdict"] is not None:
            out[v["verdict"]] += 1
        else:
            out["datum" if v["datum"] else "not analysed"] += 1
    return out


def public(row: MsaStudy, *, full: bool = True) -> dict[str, Any]:
    """A study as the API answers it (``full``: with its vectors, worst first)."""
    out: dict[str, Any] = {
        "id": row.id,
        "station_id": row.station_id,
        "study": row.study,
        "verdict": row.verdict,
        "counts": counts(row),
        "product_ids": row.product_ids,
        "reference_mm": row.reference_mm,
        "tolerance_mm": row.tolerance_mm,
        "note": row.note,
        "created_by": row.created_by,
        "created_at": row.created_at,
    }
    if full:
        out["vectors"] = row.result
    return out
