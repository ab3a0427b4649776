"""CMM results: import from CSV or Q-DAS DFQ (AQDEF) files, matched to stored products.

The CMM measures each feature point in the work frame (mm). A file names products by
serial; a result goes to that serial's latest cycle unless the file names the cycle.

CSV: a header with ``serial, point, x, y, z`` (and optionally ``cycle``), one row per point.

DFQ (AQDEF K-field format): ``K1001`` part, ``K2001/n`` characteristic number and
``K2002/n`` its description; a characteristic is one axis of one point, described
``<point>.<axis>`` (``P01.x``; ``_`` or a space also separate, the axis case-blind).
``K0001/n`` is a value of characteristic ``n``, ``K0014/n`` (or ``K0014``) the part ident:
the product serial, ``K0006`` may carry the cycle. A value set ends when a characteristic's
value appears again. Compact value lines (fields separated by 0x0F, characteristics by
0x14) are read too; the K0014 line after one gives its part ident.

Limits, checked before any parsing (413, field ``body``): :data:`MAX_FILE_BYTES` and
:data:`MAX_FILE_LINES` (some 1,700 products of 58 points as CSV). A value is a finite
number within +/- :data:`MAX_VALUE_MM`; a cycle ASCII digits.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.engine.frames import AXES, FloatArray
from backend.services.errors import ConflictError, InvalidError, TooLargeError
from backend.services.rollups import add_to_cmm_daily
from backend.services.stations import get_station, points_of
from db.models import CmmResult, PointMeasurement, Product, Station

#: The largest CMM file imported, in bytes and in lines.
MAX_FILE_BYTES = 8 << 20
MAX_FILE_LINES = 100_000
#: The largest coordinate a CMM value may have (mm), as the API's coordinates.
MAX_VALUE_MM = 10_000.0
_DIGITS = re.compile(r"[0-9]+")
_K_LINE = re.compile(r"^K(\d{4})(?:/(\d+))?\s?(.*)$")
_CHAR_NAME = re.compile(r"^(.+?)[._ ]([xyzXYZ])$")


@dataclass(frozen=True)
class CmmRow:
    """One point of one product as the CMM measured it, work frame, mm."""

    serial: str
    point: str
    xyz_mm: tuple[float, float, float]
    cycle: int | None = None
    where: str = ""


def _number(text: str, where: str) -> float:
    try:
        value = float(text.strip().replace(",", "."))
    except ValueError as exc:
        raise InvalidError(f"not a number: {text.strip()!r}", where) from exc
    if not math.isfinite(value):
        raise InvalidError("NaN or infinite value", where)
    if abs(value) > MAX_VALUE_MM:
        raise InvalidError(f"a CMM value lies within +/- {MAX_VALUE_MM:g} mm", where)
    return value


def _cycle(text: str, where: str) -> int | None:
    text = text.strip()
    if not text:
        return None
    if _DIGITS.fullmatch(text) is None or int(text) > 2**31 - 1:
        raise InvalidError(f"a cycle is a non-negative integer, got {text!r}", where)
    return int(text)


def parse_csv(text: str) -> list[CmmRow]:
    """Rows of a CMM CSV file (header ``serial,point,x,y,z[,cycle]``)."""
    reader = csv.DictReader(io.StringIO(text))
    try:
        return _csv_rows(reader)
    except csv.Error as exc:  # a bare CR in a field, a field over the csv module's limit
        raise InvalidError(f"not CSV: {exc}", f"line {reader.line_num}") from exc


def _csv_rows(reader: csv.DictReader[str]) -> list[CmmRow]:
    fields = {f.strip().lower() for f in reader.fieldnames or []}
    missing = {"serial", "point", "x", "y", "z"} - fields
    if missing:
        raise InvalidError(f"CSV header lacks {', '.join(sorted(missing))}", "line 1")
    rows = []
    for line, raw in enumerate(reader, start=2):
        record = {(k or "").strip().lower(): (v or "") for k, v in raw.items()}
        where = f"line {line}"
        serial, point = record["serial"].strip(), record["point"].strip()
        if not serial or not point:
            raise InvalidError("serial and point must be given", where)
        xyz = tuple(_number(record[a], f"{where}.{a}") for a in AXES)
        cycle = _cycle(record.get("cycle", ""), f"{where}.cycle")
        rows.append(CmmRow(serial, point, (xyz[0], xyz[1], xyz[2]), cycle, where))
    return rows


def _characteristic(description: str, where: str) -> tuple[str, int]:
    match = _CHAR_NAME.match(description.strip())
    if match is None:
        raise InvalidError(f"characteristic {description.strip()!r} is not <point>.<axis>", where)
    return match.group(1), AXES.index(match.group(2).lower())


def parse_dfq(text: str) -> list[CmmRow]:
    """Rows of a Q-DAS DFQ (AQDEF) file in K-field or compact value-line form."""
    names: dict[int, tuple[str, int]] = {}
    sets: list[tuple[dict[int, float], dict[int, str], int | None, str]] = []
    values: dict[int, float] = {}
    serials: dict[int, str] = {}
    cycle: int | None = None
    start = ""

    def close() -> None:
        nonlocal values, serials, cycle
        if values:
            sets.append((values, serials, cycle, start))
        values, serials, cycle = {}, {}, None

    for line_no, line in enumerate(text.splitlines(), start=1):
        where = f"line {line_no}"
        line = line.rstrip("\r")
        if not line.strip():
            continue
        match = _K_LINE.match(line)
        if match is None:
            if "\x0f" in line or "\x14" in line:
                close()
                start = where
                for n, field in enumerate(line.split("\x14"), start=1):
                    values[n] = _number(field.split("\x0f")[0], f"{where}.K0001/{n}")
                continue
            raise InvalidError("not a K-field line", where)
        key, index, value = int(match.group(1)), int(match.group(2) or 1), match.group(3)
        if key == 2002:
            names[index] = _characteristic(value, where)
        elif key == 1:
            if index in values:
                close()
            if not values:
                start = where
            values[index] = _number(value, where)
        elif key == 14:
            if match.group(2) is None:
                serials = {0: value.strip()}
            else:
                serials[index] = value.strip()
        elif key == 6:
            cycle = _cycle(value, where)
    close()

    rows = []
    for values_, serials_, cycle_, where in sets:
        per_point: dict[tuple[str, str], list[float | None]] = {}
        for n, value in values_.items():
            if n not in names:
                raise InvalidError(f"value for characteristic {n} without K2002/{n}", where)
            point, axis = names[n]
            serial = serials_.get(n) or serials_.get(0) or next(iter(serials_.values()), "")
            if not serial:
                raise InvalidError("value set without a part ident (K0014)", where)
            per_point.setdefault((serial, point), [None, None, None])[axis] = value
        for (serial, point), xyz in per_point.items():
            if any(v is None for v in xyz):
                raise InvalidError(f"point {point!r} lacks an axis", where)
            x, y, z = (float(v) for v in xyz if v is not None)
            rows.append(CmmRow(serial, point, (x, y, z), cycle_, where))
    return rows


def _product(session: Session, station: Station, row: CmmRow) -> Product:
    query = select(Product).where(Product.station_id == station.id, Product.serial == row.serial)
    if row.cycle is not None:
        query = query.where(Product.cycle == row.cycle)
    product = session.scalar(query.order_by(Product.cycle.desc()).limit(1))
    if product is None:
        raise InvalidError(f"no stored product {row.serial!r}", f"{row.where}.serial")
    return product


@dataclass(frozen=True)
class ImportSummary:
    products: int
    points: int
    unchanged: int


def import_rows(
    session: Session, station_name: str, rows: Sequence[CmmRow], source: str
) -> ImportSummary:
    """Store CMM rows; a repeated identical row is skipped, a changed one is 409."""
    if not rows:
        raise InvalidError("the file holds no CMM values", "file")
    station = get_station(session, station_name)
    points = {p.name: p for p in points_of(session, station.id)}
    point_ids = {name: p.id for name, p in points.items()}
    pairs: list[tuple[int, datetime, FloatArray, FloatArray]] = []
    products: dict[tuple[str, int | None], Product] = {}
    stored = 0
    unchanged = 0
    seen: set[tuple[int, int]] = set()
    for row in rows:
        if row.point not in point_ids:
            raise InvalidError(f"unknown point {row.point!r}", f"{row.where}.point")
        key = (row.serial, row.cycle)
        if key not in products:
            products[key] = _product(session, station, row)
        product = products[key]
        pair = (product.id, point_ids[row.point])
        if pair in seen:
            raise InvalidError(f"point {row.point!r} of {row.serial!r} given twice", row.where)
        seen.add(pair)
        existing = session.scalar(
            select(CmmResult).where(
                CmmResult.product_id == product.id, CmmResult.point_id == pair[1]
            )
        )
        if existing is not None:
            if (existing.x, existing.y, existing.z) == row.xyz_mm:
                unchanged += 1
                continue
            raise ConflictError(
                f"{row.serial!r} {row.point!r} has another CMM result already", row.where
            )
        hybrid = session.execute(
            select(PointMeasurement.comp_x, PointMeasurement.comp_y, PointMeasurement.comp_z).where(
                PointMeasurement.product_id == product.id, PointMeasurement.point_id == pair[1]
            )
        ).one_or_none()
        if hybrid is None:
            raise InvalidError(
                f"product {row.serial!r} has no measurement of point {row.point!r}", row.where
            )
        x, y, z = row.xyz_mm
        point = points[row.point]
        nominal = np.array([point.nominal_x, point.nominal_y, point.nominal_z])
        pairs.append(
            (
                point.id,
                product.measured_at,
                np.array(hybrid) - nominal,
                np.array(row.xyz_mm) - nominal,
            )
        )
        session.add(
            CmmResult(
                product_id=product.id,
                point_id=pair[1],
                x=x,
                y=y,
                z=z,
                measured_at=product.measured_at,
                hybrid_x=hybrid[0],
                hybrid_y=hybrid[1],
                hybrid_z=hybrid[2],
                source=source[:200],
            )
        )
        stored += 1
    add_to_cmm_daily(session, pairs)
    session.flush()
    return ImportSummary(
        products=len({p.id for p in products.values()}), points=stored, unchanged=unchanged
    )


def import_file(
    session: Session, station_name: str, filename: str, content: bytes
) -> ImportSummary:
    """Import a ``.csv`` or ``.dfq`` file (by its name; DFQ also when it starts with K).

    Raises
    ------
    TooLargeError
        Over :data:`MAX_FILE_BYTES` or :data:`MAX_FILE_LINES`, before anything is parsed.
    """
    if len(content) > MAX_FILE_BYTES:
        raise TooLargeError(f"a CMM file is at most {MAX_FILE_BYTES} bytes", "body")
    lines = content.count(b"\n") + content.count(b"\r") - content.count(b"\r\n")
    if lines > MAX_FILE_LINES:
        raise TooLargeError(f"a CMM file is at most {MAX_FILE_LINES} lines", "body")
    try:
        text = content.decode("utf-8")
    except UnicodeDecodeError:
        text = content.decode("latin-1")  # Q-DAS files are often ISO 8859-1
    lower = filename.lower()
    if lower.endswith((".dfq", ".dfd", ".dfx")) or text.lstrip().startswith("K"):
        rows = parse_dfq(text)
    elif lower.endswith(".csv"):
        rows = parse_csv(text)
    else:
        raise InvalidError("a CMM file is .csv or .dfq (Q-DAS AQDEF)", "file")
    return import_rows(session, station_name, rows, filename)


def rows_of(values: Iterable[tuple[str, str, float, float, float]]) -> list[CmmRow]:
    """CMM rows from ``(serial, point, x, y, z)`` tuples (the simulator's and tests' form)."""
    return [CmmRow(s, p, (x, y, z), None, f"row {i}") for i, (s, p, x, y, z) in enumerate(values)]
