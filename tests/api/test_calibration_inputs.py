"""A calibration's inputs (a stationary one's: both target images) live in their own table,
``calibration_inputs``: a product's ingest and the dashboards never read it (every
statement they send is looked at), and every answer that shows the inputs shows them whole
(a solve's, a calibration's review, a sensor's history, a session's review), the history
and the session review in one statement for all their calibrations."""

from __future__ import annotations

import base64
import re
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import event, inspect

from backend.services import calibrations, sessions
from backend.services.stations import get_sensor, get_station
from db.session import transaction
from tests.api.conftest import auth, factory_of
from tests.api.test_calibration_sessions import _scans
from tests.services.station_builder import FLEXIBLE, STATIONARY, Truth, readings, truth

#: The word ``inputs`` as a table or column name (``session_inputs`` is another table).
READS_INPUTS = re.compile(r"(?<![\w])(calibration_inputs|inputs)(?![\w])", re.IGNORECASE)


def _inputs(name: str) -> dict[str, Any]:
    """A target capture's inputs as a stationary solve keeps them: two seeded "images"."""
    rng = np.random.default_rng(sum(map(ord, name)))
    return {
        "flex": {"image_base64": base64.b64encode(rng.bytes(300_000)).decode(), "K": [[1.5]]},
        "stationary": {"image_base64": base64.b64encode(rng.bytes(300_000)).decode()},
        "hand_eye_calibration_id": 1,
        "sensor": name,
    }


@pytest.fixture
def imaged(client: TestClient, station: str) -> dict[str, int]:
    """The true poses in force, each stationary sensor's recorded by a stationary session
    with image inputs; the calibration id per sensor."""
    t: Truth = truth()
    made = {}
    with transaction(factory_of(client)) as session:
        station_id = get_station(session, station).id
        run = sessions.create_session(session, station, "stationary", {}, "test")
        for name in (FLEXIBLE, *STATIONARY):
            calibration = calibrations.record_calibration(
                session,
                get_sensor(session, station_id, name),
                t.T_flange_sensor if name == FLEXIBLE else t.T_base_sensor[name],
                inputs=_inputs(name),
                result={"source": "test"},
                residuals=[],
                residual_rms=None,
                warnings=[],
                who="test",
                session_id=None if name == FLEXIBLE else run.id,
            )
            calibrations.activate(session, calibration.id, "test", "images")
            made[name] = calibration.id
    made["session"] = run.id
    return made


@contextmanager
def _statements(client: TestClient) -> Iterator[list[str]]:
    """Every SQL statement the app's engine sends while the block runs."""
    engine = client.app.state.engine  # type: ignore[attr-defined]
    sent: list[str] = []

    def record(_conn: Any, _cursor: Any, statement: str, *_args: Any) -> None:
        sent.append(statement)

    event.listen(engine, "before_cursor_execute", record)
    try:
        yield sent
    finally:
        event.remove(engine, "before_cursor_execute", record)


def test_ingest_and_dashboards_never_read_the_inputs(
    client: TestClient, keys: dict[str, str], station: str, imaged: dict[str, int]
) -> None:
    body = {"station": station, "cycle": 1, "readings": readings(truth(), {"P01": (0.3, 0, 0)})}
    with _statements(client) as sent:
        for serial in ("SN1", "SN2"):
            posted = client.post(
                f"/api/v1/products/{serial}/measurements", json=body, headers=auth(keys["plc"])
            )
            assert posted.status_code == 201, posted.text
    assert posted.json()["calibration_ids"] == {n: imaged[n] for n in (FLEXIBLE, *STATIONARY)}
    assert any("JOIN active_calibrations" in s for s in sent)  # the in-force query was seen
    # The inputs are only in their table (no calibration row carries them), and no
    # statement of the ingest names it.
    engine = client.app.state.engine  # type: ignore[attr-defined]
    assert "inputs" not in {c["name"] for c in inspect(engine).get_columns("calibrations")}
    assert [s for s in sent if READS_INPUTS.search(s)] == []

    quality = auth(keys["quality"])
    views = [
        f"/api/v1/dashboards/{station}/{view}"
        for view in ("context", "overview", "points", "correlation", "window", "products")
    ]
    views += [
        f"/api/v1/dashboards/{station}/trend?point=P01",
        f"/api/v1/dashboards/{station}/window?calibration={imaged['S1']}",
        f"/api/v1/exports/{station}/products.csv",
    ]
    with _statements(client) as sent:
        for url in views:
            answer = client.get(url, headers=quality)
            assert answer.status_code == 200, (url, answer.text)
    assert sent and [s for s in sent if READS_INPUTS.search(s)] == []

    # The check can fail: a calibration's review reads them.
    with _statements(client) as sent:
        one = client.get(f"/api/v1/calibrations/{imaged['S1']}", headers=quality)
    assert one.json()["inputs"] == _inputs("S1")
    assert [s for s in sent if READS_INPUTS.search(s)] != []


def test_answers_show_the_inputs_whole(
    client: TestClient, keys: dict[str, str], station: str, imaged: dict[str, int]
) -> None:
    quality = auth(keys["quality"])
    for name in (FLEXIBLE, *STATIONARY):
        one = client.get(f"/api/v1/calibrations/{imaged[name]}", headers=quality).json()
        assert one["inputs"] == _inputs(name)
        assert one["active"] is True

    # A history and a session review: every calibration's inputs, in one statement.
    with _statements(client) as sent:
        history = client.get(f"/api/v1/stations/{station}/sensors/S2/calibrations", headers=quality)
    assert [c["inputs"] for c in history.json()["calibrations"]] == [_inputs("S2")]
    assert len([s for s in sent if "calibration_inputs" in s]) == 1
    with _statements(client) as sent:
        review = client.get(f"/api/v1/calibration-sessions/{imaged['session']}", headers=quality)
    assert [c["inputs"] for c in review.json()["calibrations"]] == [_inputs(n) for n in STATIONARY]
    assert len([s for s in sent if "calibration_inputs" in s]) == 1

    # A solve answers its inputs; the review, the history and the session show the same.
    tech = auth(keys["technician"])
    run = client.post(
        f"/api/v1/stations/{station}/calibration-sessions", json={"kind": "flexible"}, headers=tech
    ).json()
    for scan in _scans(truth().T_flange_sensor):
        client.post(
            f"/api/v1/calibration-sessions/{run['id']}/sphere-scans", json=scan, headers=tech
        )
    (solved,) = client.post(f"/api/v1/calibration-sessions/{run['id']}/solve", headers=tech).json()
    assert len(solved["inputs"]["scans"]) == 8
    assert client.get(f"/api/v1/calibrations/{solved['id']}", headers=quality).json() == solved
    history = client.get(
        f"/api/v1/stations/{station}/sensors/{FLEXIBLE}/calibrations", headers=quality
    )
    assert history.json()["calibrations"][-1] == solved
    review = client.get(f"/api/v1/calibration-sessions/{run['id']}", headers=quality).json()
    assert review["calibrations"] == [solved]
