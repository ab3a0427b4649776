"""Per point and UTC day sums kept beside the write-once rows, for the dashboards.

``point_daily`` gets each ingested product's deviations (in the ingest's transaction;
ingest binds :func:`daily_upsert_sql` straight to the driver, the statement
:func:`add_to_daily` builds through SQLAlchemy);
``cmm_daily`` gets each imported CMM result with its product's hybrid value. Both are
upserts (add to the day's row), issued in point order so that concurrent writers on
PostgreSQL lock rows in the same order and cannot deadlock.

A day's ``point_daily`` sums are kept in :data:`DAILY_SHARDS` rows per point on
PostgreSQL, a product adding to the shard of its id: each product's upserts lock their
rows until its commit, so with one row per point and day every concurrent product waited
for the one before it (its commit and WAL flush included). Readers add the shards up (sums,
counts, minima and maxima all combine). SQLite has one writer at a time: one shard.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import case
from sqlalchemy.dialects.postgresql import insert as postgresql_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session

from backend.engine.frames import AXES, FloatArray
from db.models import CmmDaily, PointDaily

#: ``point_daily`` rows per point and day, by dialect (others: 1).
DAILY_SHARDS = {"postgresql": 8}


def daily_shard(dialect: str, product_id: int) -> int:
    """The ``point_daily`` shard a product adds to (0 where the dialect has one)."""
    return product_id % DAILY_SHARDS.get(dialect, 1)


def day_of(moment: datetime) -> str:
    """``YYYY-MM-DD`` of ``moment`` in UTC (naive times are UTC)."""
    moment = moment.replace(tzinfo=UTC) if moment.tzinfo is None else moment.astimezone(UTC)
    return moment.strftime("%Y-%m-%d")


_STATEMENTS: dict[tuple[str, str], Any] = {}


def _statement(
    dialect: str,
    model: Any,
    added: Iterable[str],
    minima: Iterable[str],
    maxima: Iterable[str],
    keys: Sequence[str],
) -> Any:
    """The upsert of ``model`` for ``dialect``, built once (building it costs more than
    running it)."""
    key = (dialect, model.__tablename__)
    if key not in _STATEMENTS:
        insert = sqlite_insert if dialect == "sqlite" else postgresql_insert
        statement = insert(model)
        new, old = statement.excluded, model.__table__.c
        changes: dict[str, Any] = {c: old[c] + new[c] for c in added}
        changes.update({c: case((new[c] < old[c], new[c]), else_=old[c]) for c in minima})
        changes.update({c: case((new[c] > old[c], new[c]), else_=old[c]) for c in maxima})
        _STATEMENTS[key] = statement.on_conflict_do_update(index_elements=list(keys), set_=changes)
    return _STATEMENTS[key]


def _upsert(
    session: Session,
    model: Any,
    rows: Sequence[dict[str, Any]],
    added: Iterable[str],
    minima: Iterable[str] = (),
    maxima: Iterable[str] = (),
) -> None:
    if not rows:
        return
    keys = [c.name for c in model.__table__.primary_key.columns]
    statement = _statement(session.get_bind().dialect.name, model, added, minima, maxima, keys)
    session.execute(statement, sorted(rows, key=lambda row: tuple(row[k] for k in keys)))


#: ``point_daily``'s columns in the order :func:`daily_upsert_sql` binds them.
DAILY_COLUMNS = (
    "point_id",
    "day",
    "shard",
    "n",
    "nok",
    *(f"s_{a}" for a in AXES),
    *(f"ss_{a}" for a in AXES),
    *(f"min_{a}" for a in AXES),
    *(f"max_{a}" for a in AXES),
)


def _daily_changes() -> str:
    added = ["n", "nok", *(f"{k}_{a}" for k in ("s", "ss") for a in AXES)]
    changes = [f"{c} = point_daily.{c} + excluded.{c}" for c in added]
    for kind, op in (("min", "<"), ("max", ">")):
        changes += [
            f"{kind}_{a} = CASE WHEN excluded.{kind}_{a} {op} point_daily.{kind}_{a} "
            f"THEN excluded.{kind}_{a} ELSE point_daily.{kind}_{a} END"
            for a in AXES
        ]
    return f"ON CONFLICT (point_id, day, shard) DO UPDATE SET {', '.join(changes)}"


def daily_upsert_sql() -> str:
    """The ``point_daily`` upsert for the driver (``?`` placeholders, :data:`DAILY_COLUMNS`),
    the same statement as :func:`add_to_daily`'s, for ingest's ``executemany``.

    ``INSERT ... ON CONFLICT (point_id, day, shard) DO UPDATE`` is spelled the same by SQLite and
    PostgreSQL; sums add, extremes keep the smaller/larger. Bind rows sorted by point id.
    """
    return (
        f"INSERT INTO point_daily ({', '.join(DAILY_COLUMNS)}) "
        f"VALUES ({', '.join('?' * len(DAILY_COLUMNS))}) {_daily_changes()}"
    )


def daily_upsert_unnest_sql() -> str:
    """PostgreSQL: the same upsert of a whole product in one statement, its rows from
    arrays (``%s`` placeholders: the day, the shard, then arrays of point ids, NOK counts
    and the twelve ``s_*, ss_*, min_*, max_*`` columns; point ids ascending)."""
    floats = DAILY_COLUMNS[5:]
    arrays = ", ".join(["%s::integer[]", "%s::integer[]"] + ["%s::float8[]"] * len(floats))
    return (
        f"INSERT INTO point_daily ({', '.join(DAILY_COLUMNS)}) "
        f"SELECT u.point_id, %s, %s, 1, u.nok, {', '.join(f'u.{c}' for c in floats)} "
        f"FROM unnest({arrays}) AS u(point_id, nok, {', '.join(floats)}) "
        f"{_daily_changes()}"
    )


def add_to_daily(
    session: Session,
    moment: datetime,
    deviations: Sequence[tuple[int, FloatArray, bool]],
    shard: int = 0,
) -> None:
    """Add one product's ``(point id, deviation (3,) mm, ok)`` to the day's ``point_daily``
    (its ``shard``: :func:`daily_shard`)."""
    day = day_of(moment)
    rows = [
        {
            "point_id": point_id,
            "day": day,
            "shard": shard,
            "n": 1,
            "nok": 0 if ok else 1,
            **{f"s_{a}": float(d[j]) for j, a in enumerate(AXES)},
            **{f"ss_{a}": float(d[j]) ** 2 for j, a in enumerate(AXES)},
            **{f"min_{a}": float(d[j]) for j, a in enumerate(AXES)},
            **{f"max_{a}": float(d[j]) for j, a in enumerate(AXES)},
        }
        for point_id, d, ok in deviations
    ]
    added = ["n", "nok", *(f"{k}_{a}" for k in ("s", "ss") for a in AXES)]
    _upsert(
        session,
        PointDaily,
        rows,
        added,
        [f"min_{a}" for a in AXES],
        [f"max_{a}" for a in AXES],
    )


def add_to_cmm_daily(
    session: Session, pairs: Sequence[tuple[int, datetime, FloatArray, FloatArray]]
) -> None:
    """Add ``(point id, product time, h (3,), c (3,))`` pairs to ``cmm_daily``.

    ``h`` = compensated hybrid - nominal, ``c`` = CMM - nominal, mm.
    """
    sums: dict[tuple[int, str], dict[str, Any]] = {}
    for point_id, moment, h, c in pairs:
        key = (point_id, day_of(moment))
        row = sums.setdefault(
            key,
            {
                "point_id": key[0],
                "day": key[1],
                "n": 0,
                **{f"{k}_{a}": 0.0 for k in ("sh", "sc", "shh", "scc", "shc") for a in AXES},
            },
        )
        row["n"] += 1
        for j, a in enumerate(AXES):
            row[f"sh_{a}"] += float(h[j])
            row[f"sc_{a}"] += float(c[j])
            row[f"shh_{a}"] += float(h[j]) ** 2
            row[f"scc_{a}"] += float(c[j]) ** 2
            row[f"shc_{a}"] += float(h[j]) * float(c[j])
    added = ["n", *(f"{k}_{a}" for k in ("sh", "sc", "shh", "scc", "shc") for a in AXES)]
    _upsert(session, CmmDaily, list(sums.values()), added)
