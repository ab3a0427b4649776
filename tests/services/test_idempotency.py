"""A product post's identity: its hash (and the old canonical form's, still replayed), the
body without joints hashing as before, and the 409 rules naming their field."""

from __future__ import annotations

import pytest
from sqlalchemy import update

from backend.services import idempotency, inspection
from backend.services.errors import ConflictError
from db.models import IdempotencyRecord, Product
from db.session import make_engine, make_sessionmaker, transaction
from tests.services.station_builder import readings, truth


def _product() -> list[inspection.Reading]:
    return [
        inspection.Reading(r["point"], tuple(r["p_sensor_mm"]), r.get("T_base_flange"))
        for r in readings(truth())
    ]


def test_a_reading_without_joints_hashes_as_before_joints_existed() -> None:
    dumped = {"readings": [{"point": "A", "joints_deg": None}, {"point": "B", "joints_deg": [1]}]}
    document = idempotency.request_document(dumped)
    assert document == {"readings": [{"point": "A"}, {"point": "B", "joints_deg": [1]}]}
    assert idempotency.request_hash("S", document) == idempotency.request_hash(
        "S", {"readings": [{"point": "A"}, {"point": "B", "joints_deg": [1]}]}
    )


def test_another_request_with_a_key_or_a_cycle_is_a_conflict_naming_its_field() -> None:
    request = idempotency.ProductRequest.of("S", {"x": 1})
    assert request.digest == idempotency.request_hash("S", {"x": 1})
    request.check_key(request.digest)  # the same request: no error
    request.check_cycle(idempotency.legacy_request_hash("S", {"x": 1}), 1)
    with pytest.raises(ConflictError) as key:
        request.check_key(idempotency.request_hash("S", {"x": 2}))
    assert key.value.field == "Idempotency-Key"
    with pytest.raises(ConflictError) as cycle:
        request.check_cycle(idempotency.request_hash("T", {"x": 1}), 3)
    assert cycle.value.field == "cycle" and "cycle 3" in cycle.value.message


def test_a_product_stored_with_the_old_canonical_hash_replays(truth_url: str) -> None:
    engine = make_engine(truth_url)
    factory = make_sessionmaker(engine)
    document = {"station": "test_cell", "note": "é", "x": 1e-7}
    with transaction(factory) as session:
        first = inspection.ingest_product(
            session, "test_cell", "H", 1, None, _product(), document, "key-H"
        )
    legacy = idempotency.legacy_request_hash("H", document)
    assert legacy != idempotency.request_hash("H", document)  # the forms differ here
    with transaction(factory) as session:
        session.execute(update(Product).values(request_hash=legacy))
        session.execute(update(IdempotencyRecord).values(request_hash=legacy))
    for key in ("key-H", None):
        with transaction(factory) as session:
            again = inspection.ingest_product(
                session, "test_cell", "H", 1, None, _product(), document, key
            )
        assert again.replayed and again.body["product_id"] == first.body["product_id"]
    with transaction(factory) as session, pytest.raises(ConflictError):
        inspection.ingest_product(
            session, "test_cell", "H", 1, None, _product(), {**document, "x": 2.0}, "key-H"
        )
    engine.dispose()
