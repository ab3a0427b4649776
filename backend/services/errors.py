"""Errors of the use cases, each with the HTTP status the API answers it with."""

from __future__ import annotations


class ServiceError(Exception):
    """A refused request: ``message`` for people, ``field`` naming the input at fault."""

    status_code = 400

    def __init__(self, message: str, field: str = "") -> None:
        super().__init__(message)
        self.message = message
        self.field = field

    def as_json(self) -> dict[str, str]:
        return {"error": self.message, "field": self.field}


class NotFoundError(ServiceError):
    """The named resource does not exist."""

    status_code = 404


class ConflictError(ServiceError):
    """The request contradicts the store's state (duplicate, reused key, nothing active)."""

    status_code = 409


class InvalidError(ServiceError):
    """Input that is well-formed but wrong: an unknown point or sensor, a missing datum."""

    status_code = 422
