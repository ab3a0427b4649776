"""Times in UTC and the half-open time ranges of the queries."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta, timezone

import pytest
from sqlalchemy import column

from backend.services.errors import InvalidError
from backend.services.times import check_range, time_range, utc

NOON = datetime(2026, 3, 1, 12, 0, tzinfo=UTC)


def test_utc() -> None:
    assert utc(None) is None
    assert utc(NOON.replace(tzinfo=None)) == NOON
    assert utc(NOON.replace(tzinfo=None)).tzinfo is UTC
    two_east = NOON.astimezone(timezone(timedelta(hours=2)))
    assert utc(two_east) == NOON
    assert utc(two_east).hour == 12


def test_time_range() -> None:
    when = column("measured_at")
    assert time_range(when, None, None) == []
    conditions = time_range(when, NOON, NOON + timedelta(hours=1))
    assert [str(c) for c in conditions] == [
        "measured_at >= :measured_at_1",
        "measured_at < :measured_at_1",
    ]
    assert conditions[0].right.value == NOON
    only_end = time_range(when, None, NOON.replace(tzinfo=None))
    assert len(only_end) == 1
    assert only_end[0].right.value.tzinfo is UTC


@pytest.mark.parametrize("end", [NOON, NOON - timedelta(seconds=1)])
def test_a_range_ends_after_it_starts(end: datetime) -> None:
    with pytest.raises(InvalidError) as refused:
        check_range(NOON, end)
    assert refused.value.field == "end"
    with pytest.raises(InvalidError):
        time_range(column("t"), NOON, end)
