"""API keys per role, stored as SHA-256 digests.

A key is ``hvi_<prefix>_<secret>`` with 256 random bits, so a plain SHA-256 is as strong
as a slow password hash would be (there is nothing to brute-force) and lets a request
find its key by one indexed lookup. Only the digest and the short prefix are kept.

A key is revoked, never deleted (:func:`revoke_key`): its row keeps ``revoked_at`` and
the revocation's who, why and when are appended to the keys' audit file
(:func:`audit_path`, one JSON object a line), so a revocation is audited as an activation
is.
"""

from __future__ import annotations

import hashlib
import json
import secrets
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session

from backend.services.errors import ConflictError, InvalidError, NotFoundError
from backend.services.times import utc
from backend.settings import REPO_ROOT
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


@dataclass(frozen=True)
class KeyInfo:
    """A stored key as ``hvi keys list`` shows it (never the key itself: it is not kept)."""

    id: int
    prefix: str
    role: str
    name: str
    created_at: datetime
    revoked_at: datetime | None


def list_keys(session: Session, include_revoked: bool = False) -> list[KeyInfo]:
    """The stored keys, oldest first; revoked ones only when ``include_revoked``."""
    query = select(ApiKey).order_by(ApiKey.id)
    if not include_revoked:
        query = query.where(ApiKey.revoked_at.is_(None))
    return [
        KeyInfo(row.id, row.prefix, row.role, row.name, utc(row.created_at), utc(row.revoked_at))
        for row in session.scalars(query)
    ]


def _key_row(session: Session, key: str) -> ApiKey:
    """The row of ``key``: its id, its prefix (``hvi keys list``) or the whole key."""
    if key.isdigit():
        row = session.get(ApiKey, int(key))
    elif key.startswith("hvi_"):
        row = session.scalar(select(ApiKey).where(ApiKey.key_hash == digest(key)))
    else:
        rows = session.scalars(select(ApiKey).where(ApiKey.prefix == key)).all()
        if len(rows) > 1:
            raise ConflictError(f"prefix {key!r} names {len(rows)} keys: give the id", "key")
        row = rows[0] if rows else None
    if row is None:
        raise NotFoundError(f"no key {key!r} (give its id or prefix, hvi keys list)", "key")
    return row


def revoke_key(
    session: Session, key: str, who: str, why: str, now: datetime | None = None
) -> tuple[KeyInfo, dict[str, object]]:
    """Revoke ``key`` (id, prefix or the key): refused from the next request on. Answers
    the key and the audit record to append (:func:`append_audit`) once committed.

    Raises
    ------
    NotFoundError
        No such key.
    ConflictError
        Revoked already, or a prefix shared by several keys.
    InvalidError
        No ``who`` or no ``why``.
    """
    if not who.strip():
        raise InvalidError("say who revokes the key", "who")
    if not why.strip():
        raise InvalidError("say why the key is revoked", "why")
    row = _key_row(session, key)
    if row.revoked_at is not None:
        raise ConflictError(f"key {row.id} was revoked at {utc(row.revoked_at)}", "key")
    row.revoked_at = now or datetime.now(UTC)
    session.flush()
    info = KeyInfo(row.id, row.prefix, row.role, row.name, utc(row.created_at), row.revoked_at)
    record: dict[str, object] = {
        "action": "revoke",
        "at": row.revoked_at.isoformat(),
        "key_id": row.id,
        "prefix": row.prefix,
        "role": row.role,
        "name": row.name,
        "who": who.strip(),
        "why": why.strip(),
    }
    return info, record


def audit_path(database_url: str) -> Path:
    """The keys' audit file: beside an SQLite store, else in the repository's ``data/``
    (as the demo keys, ``backend.services.demo.keys_path``)."""
    url = make_url(database_url)
    if url.get_backend_name() == "sqlite" and url.database and url.database != ":memory:":
        return Path(url.database).resolve().parent / "keys-audit.jsonl"
    return REPO_ROOT / "data" / "keys-audit.jsonl"


def append_audit(path: Path, record: dict[str, object]) -> None:
    """Append one audit ``record`` to ``path`` (made, mode 0600, if missing)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.touch(mode=0o600, exist_ok=True)
    with path.open("a", encoding="utf-8") as audit:
        audit.write(json.dumps(record, sort_keys=True) + "\n")


def read_audit(path: Path) -> list[dict[str, object]]:
    """The records of an audit file, oldest first (none if it does not exist)."""
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line]
