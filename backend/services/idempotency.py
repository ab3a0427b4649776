"""When a product post is the same request again: its hash, and the replay and 409 rules.

A request is its serial and its body (as validated: the body's JSON form). Its hash is
the SHA-256 of the canonical JSON of ``{"serial", "body"}`` (keys sorted, by msgspec);
products stored before msgspec carry ``json.dumps(sort_keys=True)``'s, which still
matches (:meth:`ProductRequest.is_same`). A reading sent without joints hashes as it did
before readings had joints (:func:`request_document`).

The rules, checked in this order:

1. An ``Idempotency-Key`` already stored: the same request is answered from the stored
   product (a replay); another request with that key is 409 (``Idempotency-Key``).
2. The (station, serial, cycle) already stored: the same request is a replay (and the
   key, if new, is recorded for it); another is 409 (``cycle``).
3. A concurrent retry that stores the product first (the unique constraints refuse the
   second insert): the second is answered from the first, as in rule 2
   (:func:`backend.services.inspection.record_product`).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import msgspec

from backend.services.errors import ConflictError

_SORTED = msgspec.json.Encoder(order="sorted")


def request_document(body: dict[str, Any]) -> dict[str, Any]:
    """The body to hash and store, from the validated body's JSON form (which it changes
    in place): a reading's ``joints_deg`` left out where it is none."""
    for reading in body.get("readings", ()):
        if reading.get("joints_deg", 0) is None:
            del reading["joints_deg"]
    return body


def _canonical(serial: str, body: Mapping[str, Any]) -> tuple[bytes, bytes]:
    """The canonical JSON (keys sorted) of ``{"serial", "body"}``, and the body's alone."""
    body_json = _SORTED.encode(body)
    # Sorted keys: "body" < "serial".
    return b'{"body":' + body_json + b',"serial":' + _SORTED.encode(serial) + b"}", body_json


def request_hash(serial: str, body: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON (keys sorted, by msgspec) of the serial and the body."""
    return hashlib.sha256(_canonical(serial, body)[0]).hexdigest()


def legacy_request_hash(serial: str, body: Mapping[str, Any]) -> str:
    """The hash products stored before msgspec carry: ``json.dumps(sort_keys=True)``'s
    canonical form (it spells some floats and non-ASCII text differently)."""
    canonical = json.dumps({"serial": serial, "body": body}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class ProductRequest:
    """One post's identity: serial, body, its JSON (stored as the product's ``raw``) and
    hash."""

    serial: str
    body: Mapping[str, Any]
    body_json: bytes
    digest: str

    @classmethod
    def of(cls, serial: str, body: Mapping[str, Any]) -> ProductRequest:
        canonical, body_json = _canonical(serial, body)
        return cls(serial, body, body_json, hashlib.sha256(canonical).hexdigest())

    def is_same(self, stored_hash: str) -> bool:
        """Whether a stored product's hash is this request's (either canonical form)."""
        return stored_hash == self.digest or stored_hash == legacy_request_hash(
            self.serial, self.body
        )

    def check_key(self, stored_hash: str) -> None:
        """Rule 1: the key's stored request must be this one."""
        if not self.is_same(stored_hash):
            raise ConflictError(
                "this Idempotency-Key was used for another request", "Idempotency-Key"
            )

    def check_cycle(self, stored_hash: str, cycle: int) -> None:
        """Rule 2: the stored (station, serial, cycle) must be this request."""
        if not self.is_same(stored_hash):
            raise ConflictError(
                f"product {self.serial!r} cycle {cycle} is stored with other readings", "cycle"
            )
