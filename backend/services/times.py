"""Times in and out of the store, in UTC.

SQLite keeps no time zone: a value read back is naive and means UTC; PostgreSQL gives it
aware. Every answer and every bound of a query is made aware in UTC by :func:`utc`, and a
time range ``[start, end)`` becomes the conditions of :func:`time_range`.

Plausible times (docs/api.md): a product is measured between :data:`EARLIEST` and
:data:`AHEAD` after now (a PLC clock a little ahead is no reason to lose a product); a
query's bounds lie in :data:`QUERY_YEARS`. Outside them a time is a fault of the sender
(year 1 or 9999, a number read as seconds), and would otherwise pin "latest" lists or
overflow when moved to UTC.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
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


#: The earliest time a product may carry.
EARLIEST = datetime(2000, 1, 1, tzinfo=UTC)
#: How far past the station's clock a product's time may be.
AHEAD = timedelta(days=1)
#: The years a query's bound may name (UTC), first and last.
QUERY_YEARS = (1970, 2099)


def _in_utc(moment: datetime) -> datetime | None:
    """``moment`` in UTC, or ``None`` when that falls outside the years 1-9999."""
    try:
        return utc(moment)
    except OverflowError:
        return None


def measured_at_problem(moment: datetime, now: datetime | None = None) -> str | None:
    """Why ``moment`` is not a plausible time for a product measured by ``now`` (default:
    the clock), or ``None`` when it is."""
    latest = (now or datetime.now(UTC)) + AHEAD
    in_utc = _in_utc(moment)
    if in_utc is None or not EARLIEST <= in_utc <= latest:
        return (
            f"a product's time lies between {EARLIEST.date()} and a day after now "
            f"({latest.isoformat(timespec='seconds')})"
        )
    return None


def query_bound_problem(moment: datetime) -> str | None:
    """Why ``moment`` is not a plausible bound of a query, or ``None`` when it is."""
    in_utc = _in_utc(moment)
    first, last = QUERY_YEARS
    if in_utc is None or not first <= in_utc.year <= last:
        return f"a time bound lies within the years {first}-{last} (UTC)"
    return None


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
