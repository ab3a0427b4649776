"""Product ingest: unify, 3-2-1, compensate, judge, store; idempotent; refusals name fields."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from backend.services.stations import get_station
from db.models import ActiveOffsetSet, OffsetSet, OffsetValue, PointMeasurement, Product
from db.session import transaction
from tests.api.conftest import auth, factory_of
from tests.services.station_builder import POINTS, Truth, readings

URL = "/api/v1/products/{serial}/measurements"
DEVIATION = {"P01": (0.3, -0.2, 0.1), "P02": (0.0, 1.4, 0.0), "P03": (-0.5, 0.25, 0.7)}


def body(cell: Truth, cycle: int = 1, deviation: Any = None) -> dict[str, Any]:
    return {
        "station": "test_cell",
        "cycle": cycle,
        "measured_at": "2026-03-01T08:00:00Z",
        "readings": readings(cell, DEVIATION if deviation is None else deviation),
    }


def post(client: TestClient, key: str, serial: str, payload: Any, idem: str | None = None) -> Any:
    headers = auth(key)
    if idem is not None:
        headers["Idempotency-Key"] = idem
    return client.post(URL.format(serial=serial), json=payload, headers=headers)


def test_ingest_recovers_the_true_deviations(
    client: TestClient, keys: dict[str, str], cell: Truth
) -> None:
    response = post(client, keys["plc"], "SN1", body(cell))
    assert response.status_code == 201, response.text
    answer = response.json()
    assert answer["serial"] == "SN1"
    assert answer["offset_set_id"] is None
    assert set(answer["calibration_ids"]) == {"flex", "S1", "S2", "S3", "S4"}
    by_point = {p["point"]: p for p in answer["points"]}
    for name, *_ in POINTS:
        expected = np.array(DEVIATION.get(name, (0.0, 0.0, 0.0)))
        assert by_point[name]["deviation_mm"] == pytest.approx(expected, abs=1e-6)
        assert by_point[name]["work_mm"] == pytest.approx(cell.nominal[name] + expected, abs=1e-6)
    assert by_point["P01"]["ok"] is True
    assert by_point["P02"]["ok"] is False  # 1.4 mm in y, tolerance 1.0
    assert by_point["P03"]["ok"] is True  # 0.7 mm within 0.8
    assert answer["ok"] is False
    T_work_base = np.array(answer["T_work_base"])
    assert T_work_base @ cell.T_base_work == pytest.approx(np.eye(4), abs=1e-6)


def test_stored_whole_with_raw_and_ids(
    client: TestClient, keys: dict[str, str], cell: Truth
) -> None:
    payload = body(cell)
    answer = post(client, keys["plc"], "SN1", payload).json()
    with transaction(factory_of(client)) as session:
        product = session.get(Product, answer["product_id"])
        assert product is not None
        assert product.raw["readings"][3]["p_sensor_mm"] == payload["readings"][3]["p_sensor_mm"]
        rows = session.scalars(
            select(PointMeasurement).where(PointMeasurement.product_id == product.id)
        ).all()
        assert len(rows) == len(POINTS)
        assert {r.calibration_id for r in rows} == set(answer["calibration_ids"].values())
        p01 = next(r for r in rows if r.raw_x == payload["readings"][3]["p_sensor_mm"][0])
        assert (p01.comp_x, p01.comp_y, p01.comp_z) == (p01.work_x, p01.work_y, p01.work_z)
    listing = client.get("/api/v1/products/SN1?station=test_cell", headers=auth(keys["quality"]))
    assert listing.status_code == 200
    assert listing.json()[0]["product_id"] == answer["product_id"]


def test_active_offset_set_compensates(
    client: TestClient, keys: dict[str, str], cell: Truth
) -> None:
    with transaction(factory_of(client)) as session:
        station = get_station(session, "test_cell")
        offsets = OffsetSet(station_id=station.id, product_ids=[], created_by="t")
        session.add(offsets)
        session.flush()
        from backend.services.stations import points_of

        for p in points_of(session, station.id):
            session.add(OffsetValue(offset_set_id=offsets.id, point_id=p.id, dx=-0.3, dy=0.2, dz=0))
        session.add(ActiveOffsetSet(station_id=station.id, offset_set_id=offsets.id))
        offset_set_id = offsets.id
    answer = post(client, keys["plc"], "SN1", body(cell)).json()
    assert answer["offset_set_id"] == offset_set_id
    p01 = next(p for p in answer["points"] if p["point"] == "P01")
    assert p01["work_mm"] == pytest.approx(cell.nominal["P01"] + [0.3, -0.2, 0.1], abs=1e-6)
    assert p01["deviation_mm"] == pytest.approx([0.0, 0.0, 0.1], abs=1e-6)


def test_idempotency(client: TestClient, keys: dict[str, str], cell: Truth) -> None:
    payload = body(cell)
    first = post(client, keys["plc"], "SN1", payload, idem="k-1")
    again = post(client, keys["plc"], "SN1", payload, idem="k-1")
    assert again.status_code == 201
    assert again.headers["Idempotent-Replayed"] == "true"
    assert again.json() == first.json()
    other = body(cell, deviation={"P01": (0.5, 0.0, 0.0)})
    conflict = post(client, keys["plc"], "SN1", other, idem="k-1")
    assert conflict.status_code == 409
    assert conflict.json()["field"] == "Idempotency-Key"
    # Without a key, (station, serial, cycle) is the identity.
    replay = post(client, keys["plc"], "SN1", payload)
    assert replay.status_code == 201
    assert replay.json()["product_id"] == first.json()["product_id"]
    conflict = post(client, keys["plc"], "SN1", other)
    assert conflict.status_code == 409
    assert conflict.json()["field"] == "cycle"
    assert post(client, keys["plc"], "SN1", body(cell, cycle=2)).status_code == 201
    # A used key is another request's whatever the body names: even an unknown station.
    elsewhere = {**payload, "station": "no_such_station"}
    conflict = post(client, keys["plc"], "SN1", elsewhere, idem="k-1")
    assert conflict.status_code == 409
    assert conflict.json()["field"] == "Idempotency-Key"
    # A new key on a stored (station, serial, cycle) with its body replays it.
    replay = post(client, keys["plc"], "SN1", payload, idem="k-2")
    assert replay.status_code == 201
    assert replay.headers["Idempotent-Replayed"] == "true"
    assert replay.json()["product_id"] == first.json()["product_id"]
    with transaction(factory_of(client)) as session:
        assert session.scalar(select(func.count(Product.id))) == 2


@pytest.mark.parametrize("role", ["admin", "technician", "quality"])
def test_only_the_plc_posts(
    client: TestClient, keys: dict[str, str], cell: Truth, role: str
) -> None:
    assert post(client, keys[role], "SN1", body(cell)).status_code == 403
    assert client.post(URL.format(serial="SN1"), json=body(cell)).status_code == 401


def test_plc_reads_no_products(client: TestClient, keys: dict[str, str], cell: Truth) -> None:
    response = client.get("/api/v1/products/SN1?station=test_cell", headers=auth(keys["plc"]))
    assert response.status_code == 403


def _refused(client: TestClient, key: str, payload: Any, serial: str = "SN1") -> tuple[int, str]:
    response = post(client, key, serial, payload)
    assert response.status_code >= 400, response.text
    return response.status_code, response.json().get("field", "")


def test_bad_readings_are_refused_naming_the_field(
    client: TestClient, keys: dict[str, str], cell: Truth
) -> None:
    plc = keys["plc"]
    good = body(cell)

    def variant(**change: Any) -> dict[str, Any]:
        payload = {**good, "readings": [dict(r) for r in good["readings"]]}
        for path, value in change.items():
            index, name = path.split("__")
            payload["readings"][int(index[1:])][name] = value
        return payload

    assert _refused(client, plc, variant(r2__point="P99")) == (422, "readings[2].point")
    assert _refused(client, plc, variant(r2__point="P01")) == (422, "readings[3].point")
    missing = {**good, "readings": good["readings"][:-1]}
    assert _refused(client, plc, missing) == (422, "readings")
    assert _refused(client, plc, variant(r3__p_sensor_mm=[1, 2])) == (
        422,
        "readings[3].p_sensor_mm[2]",
    )
    assert _refused(client, plc, variant(r3__p_sensor_mm=[1, "a", 3])) == (
        422,
        "readings[3].p_sensor_mm[1]",
    )
    no_pose = variant()
    del no_pose["readings"][3]["T_base_flange"]
    assert _refused(client, plc, no_pose) == (422, "readings[3].T_base_flange")
    assert _refused(client, plc, variant(r0__T_base_flange={"xyzabc": [0, 0, 0, 0, 0, 0]})) == (
        422,
        "readings[0].T_base_flange",
    )
    skewed = np.eye(4)
    skewed[0, 1] = 0.5
    assert _refused(client, plc, variant(r3__T_base_flange=skewed.tolist())) == (
        422,
        "readings[3].T_base_flange",
    )
    assert _refused(client, plc, variant(r3__sensor="S1")) == (422, "readings[3].sensor")
    assert _refused(client, plc, variant(r3__sensor="ghost")) == (422, "readings[3].sensor")
    assert _refused(client, plc, variant(r3__colour="red")) == (422, "readings[3].colour")
    assert _refused(client, plc, {**good, "station": "ghost"}) == (404, "station")
    assert _refused(client, plc, {**good, "cycle": -1}) == (422, "cycle")
    assert _refused(client, plc, {**good, "cycle": 2**40}) == (422, "cycle")
    assert _refused(client, plc, {k: v for k, v in good.items() if k != "station"}) == (
        422,
        "station",
    )
    assert _refused(client, plc, good, serial="bad serial!") == (422, "serial")
    assert _refused(client, plc, {**good, "measured_at": "noon"}) == (422, "measured_at")
    with transaction(factory_of(client)) as session:
        assert session.scalar(select(func.count(Product.id))) == 0


def test_nan_reading_is_refused(client: TestClient, keys: dict[str, str], cell: Truth) -> None:
    import json

    text = json.dumps(body(cell)).replace(
        str(body(cell)["readings"][4]["p_sensor_mm"][2]), "NaN", 1
    )
    response = client.post(
        URL.format(serial="SN1"),
        content=text,
        headers={**auth(keys["plc"]), "Content-Type": "application/json"},
    )
    assert response.status_code == 422
    assert response.json()["field"] == "readings[4].p_sensor_mm[2]"


def test_without_active_calibration_is_409(
    client: TestClient, keys: dict[str, str], station: str
) -> None:
    from tests.services.station_builder import truth

    status, field = _refused(client, keys["plc"], body(truth()))
    assert status == 409
    assert field.startswith("readings[")


def test_joints_go_with_flexible_readings_only(
    client: TestClient, keys: dict[str, str], cell: Truth
) -> None:
    payload = body(cell)
    flexible = next(k for k, r in enumerate(payload["readings"]) if "T_base_flange" in r)
    stationary = next(k for k, r in enumerate(payload["readings"]) if "T_base_flange" not in r)
    with_joints = {**payload, "readings": [dict(r) for r in payload["readings"]]}
    with_joints["readings"][flexible]["joints_deg"] = [0.0, -90.0, 90.0, 0.0, 10.0, 0.0]
    # No robot calibration in force: the joints are kept in the request, the pose used.
    answer = post(client, keys["plc"], "SN1", with_joints)
    assert answer.status_code == 201, answer.text
    plain = post(client, keys["plc"], "SN2", payload).json()
    assert [p["work_mm"] for p in answer.json()["points"]] == [
        p["work_mm"] for p in plain["points"]
    ]
    short = {**with_joints, "readings": [dict(r) for r in with_joints["readings"]]}
    short["readings"][flexible]["joints_deg"] = [0.0] * 5
    assert _refused(client, keys["plc"], short, "SN3") == (
        422,
        f"readings[{flexible}].joints_deg[5]",
    )
    wrong = {**payload, "readings": [dict(r) for r in payload["readings"]]}
    wrong["readings"][stationary]["joints_deg"] = [0.0] * 6
    assert _refused(client, keys["plc"], wrong, "SN3") == (
        422,
        f"readings[{stationary}].joints_deg",
    )


@pytest.mark.sqlite_only
def test_a_writer_queued_past_the_busy_timeout_is_503(
    client: TestClient, keys: dict[str, str], cell: Truth, monkeypatch: pytest.MonkeyPatch
) -> None:
    import db.session
    from backend.services import writer_lock

    monkeypatch.setattr(db.session, "SERVER_BUSY_TIMEOUT_MS", 100)
    app: Any = client.app
    writer = writer_lock.writer_of(app.state.engine).lock
    writer.acquire()  # another request of this process is writing, and stays
    try:
        response = post(client, keys["plc"], "SN1", body(cell))
    finally:
        writer.release()
    assert response.status_code == 503
    assert response.headers["Retry-After"]
    assert post(client, keys["plc"], "SN1", body(cell)).status_code == 201


def test_openapi_documents_the_body_and_answer_models(client: TestClient) -> None:
    # The route reads the raw body itself: the document must still show the models.
    doc = client.get("/api/v1/openapi.json").json()
    operation = doc["paths"][URL.format(serial="{serial}")]["post"]
    assert operation["requestBody"] == {
        "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/MeasurementsCreate"}}
        },
        "required": True,
    }
    answer = operation["responses"]["201"]["content"]["application/json"]["schema"]
    assert answer == {"$ref": "#/components/schemas/ProductPublic"}
    schemas = doc["components"]["schemas"]
    assert schemas["MeasurementsCreate"]["required"] == ["station", "cycle", "readings"]
    assert "PointReadingCreate" in schemas


@pytest.mark.parametrize(
    ("content", "content_type", "field"),
    [
        (b"", "application/json", ""),  # no body
        (b'{"station": ', "application/json", "[12]"),  # FastAPI's: where the JSON breaks
        (b"[]", "application/json", ""),
        (b'{"station": "test_cell"}', "text/plain", ""),  # not JSON
    ],
)
def test_unreadable_bodies_are_422(
    client: TestClient, keys: dict[str, str], content: bytes, content_type: str, field: str
) -> None:
    response = client.post(
        URL.format(serial="SN1"),
        content=content,
        headers={**auth(keys["plc"]), "Content-Type": content_type},
    )
    assert response.status_code == 422, response.text
    assert response.json()["field"] == field


def test_a_body_error_names_the_field_and_writes_nothing(
    client: TestClient, keys: dict[str, str], cell: Truth
) -> None:
    payload = body(cell)
    payload["readings"][2]["p_sensor_mm"] = [1.0, "x", 0.0]
    response = post(client, keys["plc"], "SN1", payload, idem="k-bad")
    assert response.status_code == 422
    assert response.json()["field"] == "readings[2].p_sensor_mm[1]"
    good = post(client, keys["plc"], "SN1", body(cell), idem="k-bad")
    assert good.status_code == 201 and "Idempotent-Replayed" not in good.headers


def test_ingests_of_one_process_take_turns_on_sqlite_and_overlap_on_postgresql(
    client: TestClient, keys: dict[str, str], cell: Truth
) -> None:
    for k in range(3):
        assert post(client, keys["plc"], f"T{k}", body(cell)).status_code == 201
    limiter = client.app.state.ingest_limiter  # type: ignore[attr-defined]
    if client.app.state.engine.dialect.name == "sqlite":  # type: ignore[attr-defined]
        assert limiter.total_tokens == 1  # one writer at a time: one ingest thread
        assert limiter.borrowed_tokens == 0  # and it is let go after each product
    else:
        assert limiter is None  # anyio's default pool
