"""Rows read by id, the one way: the row, or a 404 that names what is missing."""

from __future__ import annotations

from typing import TypeVar

from sqlalchemy.orm import Session

from backend.services.errors import NotFoundError

Row = TypeVar("Row")


def get_row(session: Session, model: type[Row], row_id: int, what: str, field: str) -> Row:
    """The ``model`` row ``row_id``; :class:`NotFoundError` ``"no {what} {row_id}"`` on
    ``field`` if there is none."""
    row = session.get(model, row_id)
    if row is None:
        raise NotFoundError(f"no {what} {row_id}", field)
    return row
