"""Errors of the use cases, each with the HTTP status the API answers it with."""

from __future__ import annotations

from backend.engine.errors import FieldError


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


class TooLargeError(ServiceError):
    """An input over a stated size limit, refused before any work (413)."""

    status_code = 413
