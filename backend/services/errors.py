"""Errors of the use cases, each with the HTTP status the API answers it with."""

from __future__ import annotations

from typing import TypeVar

from backend.engine.errors import FieldError

Row = TypeVar("Row")


class ServiceError(FieldError):
    """A refused request: ``message`` for people, ``field`` naming the input at fault."""

    status_code = 400


class NotFoundError(ServiceError):
    """The named resource does not exist."""

    status_code = 404


class ConflictError(ServiceError):
    """The request contradicts the store's state (duplicate, reused key, nothing active)."""

    status_code = 409


class InvalidError(ServiceError):
    """Input that is well-formed but wrong: an unknown point or sensor, a missing datum."""

    status_code = 422


def found(row: Row | None, message: str, field: str) -> Row:
    """``row`` when the store has it, else :class:`NotFoundError` (``message``, ``field``)."""
    if row is None:
        raise NotFoundError(message, field)
    return row
