"""The ingest's statements: straight to the driver on the hot path, every column by name.

One round trip reads what is in force for a product (:data:`IN_FORCE_SQL`); the writes
are one product row, the point rows (SQLite: one ``executemany``; PostgreSQL: one
statement of arrays), the ``Idempotency-Key`` record and the day-rollup upserts. Rows
read come back with the columns named as in the statements (``row.calibration_id``).
The reads of what never changes (a station's sensors and points, a calibration's pose,
an offset set's values) are Core selects, run once per row and kept by the service.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any, NamedTuple

import msgspec
from sqlalchemy import Row, select
from sqlalchemy.engine import Connection, Dialect
from sqlalchemy.orm import Session

from db.models import (
    Calibration,
    FeaturePoint,
    OffsetValue,
    PointMeasurement,
    Product,
    RobotModel,
    Sensor,
)

AXES = ("x", "y", "z")

#: What is in force (calibrations, offset set, robot model), one row per sensor of the
#: station, and in the same round trip the
#: product this (serial, cycle) already is and the product this Idempotency-Key already
#: stored (at most one of each: both are unique). Parameters: serial, cycle, key, station.
IN_FORCE_SQL = (
    "SELECT st.id AS station_id, st.created_at AS station_created_at, "
    "se.id AS sensor_id, c.id AS calibration_id, c.created_at AS calibration_created_at, "
    "os.id AS offset_set_id, os.created_at AS offset_set_created_at, "
    "rm.id AS robot_model_id, rm.created_at AS robot_model_created_at, "
    "p.id AS product_id, p.request_hash AS product_hash, "
    "ir.product_id AS key_product_id, ir.request_hash AS key_hash "
    "FROM stations st JOIN sensors se ON se.station_id = st.id "
    "LEFT JOIN active_calibrations ac ON ac.sensor_id = se.id "
    "LEFT JOIN calibrations c ON c.id = ac.calibration_id "
    "LEFT JOIN active_offset_sets ao ON ao.station_id = st.id "
    "LEFT JOIN offset_sets os ON os.id = ao.offset_set_id "
    "LEFT JOIN active_robot_models ar ON ar.station_id = st.id "
    "LEFT JOIN robot_models rm ON rm.id = ar.robot_model_id "
    "LEFT JOIN products p ON p.station_id = st.id AND p.serial = ? AND p.cycle = ? "
    "LEFT JOIN idempotency_records ir ON ir.key = ? "
    "WHERE st.name = ?"
)
KEY_SQL = (
    "SELECT product_id AS key_product_id, request_hash AS key_hash "
    "FROM idempotency_records WHERE key = ?"
)


class ProductRow(NamedTuple):
    """A ``products`` row as ingest binds it (the fields are the columns)."""

    station_id: int
    serial: str
    cycle: int
    measured_at: Any  # the driver's form of a ``Stamp`` (:attr:`IngestSql.stamp`)
    received_at: Any
    ok: bool
    T_work_base: str  # JSON
    rps_residuals: str  # JSON
    calibration_ids: str  # JSON
    offset_set_id: int | None
    robot_model_id: int | None
    raw: str  # JSON: the request body
    request_hash: str


#: A ``point_measurements`` row as ingest binds it (SQLite), after the product's id.
POINT_COLUMNS = (
    "point_id",
    "measured_at",
    "calibration_id",
    *(f"{kind}_{a}" for kind in ("raw", "base", "work", "comp", "dev") for a in AXES),
    "ok",
)
KEY_COLUMNS = ("key", "request_hash", "product_id", "created_at")


def _insert(table: str, columns: Sequence[str]) -> str:
    names = ", ".join(f'"{c}"' if c != c.lower() else c for c in columns)
    return f"INSERT INTO {table} ({names}) VALUES ({', '.join('?' * len(columns))})"


_PRODUCT_SQL = _insert("products", ProductRow._fields)
_POINT_SQL = _insert("point_measurements", ("product_id", *POINT_COLUMNS))
_KEY_INSERT_SQL = _insert("idempotency_records", KEY_COLUMNS)
#: PostgreSQL: a product's point rows in one statement, each column an array (a multi-row
#: VALUES of 58 x 20 parameters costs psycopg more to parse than the insert itself).
#: Parameters: product id, measured at, then arrays of point ids, calibration ids, the
#: fifteen ``raw_x .. dev_z`` and ``ok``.
_POINT_UNNEST_SQL = (
    f"INSERT INTO point_measurements (product_id, measured_at, point_id, calibration_id, "
    f"{', '.join(POINT_COLUMNS[3:])}) SELECT %s, %s, u.* FROM unnest(%s::integer[], "
    f"%s::integer[], {', '.join(['%s::float8[]'] * 15)}, %s::boolean[]) AS u"
)


@dataclass(frozen=True)
class IngestSql:
    """The hot path's statements in one dialect's parameter style, and how it binds times.

    ``arrays``: a product's point and rollup rows go as arrays in one statement each
    (PostgreSQL), else as one ``executemany`` of row tuples.
    """

    in_force_sql: str
    key_sql: str
    product_sql: str
    point_sql: str
    key_insert_sql: str
    daily_sql: str
    returning: bool
    arrays: bool
    stamp: Callable[[datetime], Any]  # datetime -> what the driver gets for a ``Stamp``

    def in_force(
        self, connection: Connection, serial: str, cycle: int, key: str | None, station: str
    ) -> Sequence[Row[Any]]:
        """:data:`IN_FORCE_SQL`'s rows (none: no such station, or it has no sensors)."""
        return connection.exec_driver_sql(
            self.in_force_sql, (serial, cycle, key, station)
        ).fetchall()

    def key_record(self, connection: Connection, key: str) -> Row[Any] | None:
        """The product an ``Idempotency-Key`` stored (``key_product_id``, ``key_hash``)."""
        return connection.exec_driver_sql(self.key_sql, (key,)).first()

    def insert_product(self, connection: Connection, row: ProductRow) -> int:
        """The new product's id."""
        result = connection.exec_driver_sql(self.product_sql, row)
        return int(result.scalar_one() if self.returning else result.lastrowid)

    def insert_points(self, connection: Connection, product_id: int, rows: Any) -> None:
        """``rows``: :data:`POINT_COLUMNS` tuples; with ``arrays`` the tuple of the measured
        time and the column arrays (:data:`_POINT_UNNEST_SQL`'s parameters)."""
        if self.arrays:
            connection.exec_driver_sql(self.point_sql, (product_id, *rows))
        else:
            connection.exec_driver_sql(self.point_sql, [(product_id, *row) for row in rows])

    def insert_key(
        self, connection: Connection, key: str, digest: str, product_id: int, at: datetime
    ) -> None:
        connection.exec_driver_sql(self.key_insert_sql, (key, digest, product_id, self.stamp(at)))

    def add_to_daily(self, connection: Connection, day: str, shard: int, rows: Any) -> None:
        """``rows``: ``point_daily`` tuples but the shard (point id, day, n, nok, sums ...),
        point ids ascending; with ``arrays`` the day-rollup statement's arrays."""
        if self.arrays:
            connection.exec_driver_sql(self.daily_sql, (day, shard, *rows))
        else:
            connection.exec_driver_sql(
                self.daily_sql, [(pid, on, shard, *sums) for pid, on, *sums in rows]
            )


_SQL: dict[str, IngestSql] = {}


def ingest_sql(
    dialect: Dialect, daily_upsert: Callable[[], str], daily_upsert_arrays: Callable[[], str]
) -> IngestSql:
    """The statements for ``dialect``, made on its first product and kept: every later call
    is one dict look-up. The day-rollup upsert is the rollups' (``daily_upsert()``, ``?``
    placeholders), or on PostgreSQL its array form (``daily_upsert_arrays()``)."""
    known = _SQL.get(dialect.name)
    if known is not None:
        return known
    qmark = dialect.paramstyle == "qmark"

    def sql(text: str) -> str:
        return text if qmark else text.replace("?", "%s")

    processor = Product.__table__.c.measured_at.type.dialect_impl(dialect).bind_processor(dialect)
    returning = dialect.name != "sqlite"
    arrays = dialect.name == "postgresql"
    made = IngestSql(
        in_force_sql=sql(IN_FORCE_SQL),
        key_sql=sql(KEY_SQL),
        product_sql=sql(_PRODUCT_SQL) + (" RETURNING id" if returning else ""),
        point_sql=_POINT_UNNEST_SQL if arrays else sql(_POINT_SQL),
        key_insert_sql=sql(_KEY_INSERT_SQL),
        daily_sql=daily_upsert_arrays() if arrays else sql(daily_upsert()),
        returning=returning,
        arrays=arrays,
        stamp=processor if processor is not None else (lambda moment: moment),
    )
    _SQL[dialect.name] = made
    return made


def product_points(session: Session, product_id: int) -> Sequence[Any]:
    """A stored product's points in point order: ``name``, ``ok``, ``work_x`` .. ``dev_z``
    and the point's ``tol_x`` .. ``tol_z``."""
    pm, fp = PointMeasurement, FeaturePoint
    return session.execute(
        select(
            fp.name,
            pm.ok,
            *(pm.__table__.c[f"{kind}_{a}"] for kind in ("work", "comp", "dev") for a in AXES),
            fp.tol_x,
            fp.tol_y,
            fp.tol_z,
        )
        .join(fp, fp.id == pm.point_id)
        .where(pm.product_id == product_id)
        .order_by(fp.ordinal)
    ).all()


# --- what never changes, read once per row ---------------------------------------------


def station_sensors(session: Session, station_id: int) -> Sequence[Any]:
    """A station's sensors: ``id``, ``name``, ``kind``."""
    return session.execute(
        select(Sensor.id, Sensor.name, Sensor.kind).where(Sensor.station_id == station_id)
    ).all()


def station_points(session: Session, station_id: int) -> Sequence[Any]:
    """A station's feature points in point order: ``id``, ``name``, ``sensor_id``,
    ``nominal_x`` .. ``tol_z``, ``rps_role``."""
    return session.execute(
        select(
            FeaturePoint.id,
            FeaturePoint.name,
            FeaturePoint.sensor_id,
            FeaturePoint.nominal_x,
            FeaturePoint.nominal_y,
            FeaturePoint.nominal_z,
            FeaturePoint.tol_x,
            FeaturePoint.tol_y,
            FeaturePoint.tol_z,
            FeaturePoint.rps_role,
        )
        .where(FeaturePoint.station_id == station_id)
        .order_by(FeaturePoint.ordinal)
    ).all()


def calibration_poses(session: Session, ids: Sequence[int]) -> Sequence[Any]:
    """Calibrations' ``id``, ``T`` and ``kind``."""
    return session.execute(
        select(Calibration.id, Calibration.T, Calibration.kind).where(Calibration.id.in_(ids))
    ).all()


def robot_model_json(session: Session, robot_model_id: int) -> dict[str, Any]:
    """A robot model's ``model`` (``RobotCalibration.as_json``)."""
    model: dict[str, Any] = session.execute(
        select(RobotModel.model).where(RobotModel.id == robot_model_id)
    ).scalar_one()
    return model


def offset_values(session: Session, offset_set_id: int) -> Sequence[Any]:
    """An offset set's values: ``point_id``, ``dx``, ``dy``, ``dz``."""
    return session.execute(
        select(OffsetValue.point_id, OffsetValue.dx, OffsetValue.dy, OffsetValue.dz).where(
            OffsetValue.offset_set_id == offset_set_id
        )
    ).all()


_NUMBERS = msgspec.json.Encoder()


def array_literal(values: Sequence[float] | Sequence[int]) -> str:
    """A PostgreSQL array literal of finite numbers, exact: msgspec writes each double as
    the shortest text that reads back as the same double (as ``repr`` does; PostgreSQL
    reads it so), the whole list in one C call (psycopg's list dumper inspects every
    element: slower than the insert)."""
    return "{" + _NUMBERS.encode(values)[1:-1].decode("ascii") + "}"


def bool_array_literal(values: Sequence[bool]) -> str:
    """A PostgreSQL ``boolean[]`` literal."""
    return "{" + ",".join("t" if v else "f" for v in values) + "}"
