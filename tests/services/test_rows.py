"""Rows read by id: the row, or a not-found that names what is missing and its field."""

from __future__ import annotations

import pytest
from sqlalchemy.orm import Session

from backend.services.errors import NotFoundError
from backend.services.rows import get_row
from db.models import Station


def test_a_stored_row_is_found(session: Session) -> None:
    station = Station(name="cell_a", config={"name": "cell_a"})
    session.add(station)
    session.flush()
    session.expunge_all()  # read from the store, not the session's identity map
    row = get_row(session, Station, station.id, "station", "station_id")
    assert (row.id, row.name) == (station.id, "cell_a")


def test_a_missing_row_is_not_found_on_its_field(session: Session) -> None:
    missing = 4242
    assert session.get(Station, missing) is None
    with pytest.raises(NotFoundError) as info:
        get_row(session, Station, missing, "station", "station_id")
    assert info.value.message == f"no station {missing}"
    assert info.value.field == "station_id"
    assert info.value.status_code == 404
