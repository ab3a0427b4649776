"""API keys per role, stored as SHA-256 digests.

A key is ``hvi_<prefix>_<secret>`` with 256 random bits, so a plain SHA-256 is as strong
as a slow password hash would be (there is nothing to brute-force) and lets a request
find its key by one indexed lookup. Only the digest and the short prefix are kept.
"""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass

from sqlalchemy.orm import Session

from backend.services.errors import InvalidError
from db.models import ApiKey

ROLES = ("admin", "technician", "quality", "plc")


@dataclass(frozen=True)
class Principal:
    """Who is calling: the key's id, role and name (the name is what audits record)."""

    key_id: int
    role: str
    name: str


def digest(key: str) -> str:
    """Hex SHA-256 of a key as stored."""
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def create_key(session: Session, role: str, name: str = "") -> tuple[ApiKey, str]:
    """A new key for ``role``; returns the stored row and the key itself (shown once)."""
    if role not in ROLES:
        raise InvalidError(f"unknown role {role!r}; roles are {', '.join(ROLES)}", "role")
    prefix = secrets.token_hex(4)
    key = f"hvi_{prefix}_{secrets.token_urlsafe(32)}"
    row = ApiKey(prefix=prefix, key_hash=digest(key), role=role, name=name or f"{role}-{prefix}")
    session.add(row)
    session.flush()
    return row, key


_LOOKUP = "SELECT id, role, name, revoked_at FROM api_keys WHERE key_hash = ?"


def authenticate(session: Session, key: str) -> Principal | None:
    """The principal of ``key``, or ``None`` when it is unknown or revoked.

    One indexed lookup by digest, straight to the driver (every request makes it; a
    revocation counts from the next request, so nothing is cached).
    """
    connection = session.connection()
    lookup = _LOOKUP if connection.dialect.paramstyle == "qmark" else _LOOKUP.replace("?", "%s")
    row = connection.exec_driver_sql(lookup, (digest(key),)).first()
    if row is None or row[3] is not None:
        return None
    return Principal(key_id=row[0], role=row[1], name=row[2])
