"""Times in and out of the store, in UTC.

SQLite keeps no time zone: a value read back is naive and means UTC; PostgreSQL gives it
aware. Every answer and every bound of a query is made aware in UTC by :func:`utc`, and a
time range ``[start, end)`` becomes the conditions of :func:`time_range`.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, overload

from backend.services.errors import InvalidError


@overload
def utc(moment: datetime) -> datetime: ...
@overload
def utc(moment: datetime | None) -> datetime | None: ...
def utc(moment: datetime | None) -> datetime | None:
    """``moment`` in UTC (naive values are UTC); ``None`` stays ``None``."""
    if moment is None:
        return None
    return moment.replace(tzinfo=UTC) if moment.tzinfo is None else moment.astimezone(UTC)


def check_range(start: datetime | None, end: datetime | None) -> None:
    """Refuse a range whose end is not after its start (field ``end``)."""
    start, end = utc(start), utc(end)
    if start is not None and end is not None and end <= start:
        raise InvalidError("end must be after start", "end")


def time_range(column: Any, start: datetime | None, end: datetime | None) -> list[Any]:
    """Conditions ``start <= column < end`` (UTC; either may be ``None``)."""
    check_range(start, end)
    start, end = utc(start), utc(end)
    conditions = []
    if start is not None:
        conditions.append(column >= start)
    if end is not None:
        conditions.append(column < end)
    return conditions
