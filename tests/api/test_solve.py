"""``POST /api/v1/solve/{kind}``: the contract over REST, valid and invalid bodies; a key
of any role, and the concurrent solves bounded (503 with ``Retry-After`` past them)."""

from __future__ import annotations

import base64
import json
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.api.main import create_app
from backend.api.routes import solve
from backend.services.keys import create_key
from backend.settings import Settings
from db.migrate import upgrade
from db.session import transaction
from tests.utils.bodies import VALID_SOLVES, accuracy_body, stationary_body, valid_solve


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    """The API on a store holding one key (a PLC's: any role may solve), sent by default."""
    url = f"sqlite:///{tmp_path_factory.mktemp('solve') / 'hvi.db'}"
    upgrade(url)
    app = create_app(Settings(DATABASE_URL=url))  # type: ignore[call-arg]
    with transaction(app.state.sessionmaker) as session:
        _, key = create_key(session, "plc")
    with TestClient(app, headers={"X-API-Key": key}) as client:
        yield client
    app.state.engine.dispose()


def post(api: TestClient, kind: str, body: Any) -> tuple[int, Any]:
    response = api.post(f"/api/v1/solve/{kind}", json=body)
    assert "Traceback" not in response.text
    return response.status_code, response.json()


@pytest.mark.parametrize("case", VALID_SOLVES)
def test_valid_bodies_are_solved(api: TestClient, case: str) -> None:
    kind, body, check = valid_solve(case)
    status, answer = post(api, kind, body)
    assert status == 200
    check(answer)


@pytest.mark.parametrize(
    ("kind", "body", "field"),
    [
        ("flexible", {"scans": [{"motion": "rotation"}]}, "scans[0].T_base_flange"),
        ("stationary", {}, "T_base_flange"),
        ("workpiece", {"nominal_work_mm": [], "measured_base_mm": {}}, "nominal_work_mm"),
        ("accuracy", {"points": []}, "points"),
        ("msa", {"study": "grr", "values_mm": [[1, 2], [3]], "tolerance_mm": 1}, "values_mm[1]"),
        (
            "msa",
            {"study": "type1", "values_mm": [1, 2], "reference_mm": 0, "tolerance_mm": 1},
            "values_mm",
        ),
        ("msa", {"study": "grr", "values_mm": [[1, 2], [3, 5]], "tolerance_mm": 0}, "tolerance_mm"),
        ("msa", {"study": "rr"}, "study"),
        ("nonsense", {}, "kind"),
    ],
)
def test_bad_bodies_answer_422_with_the_field(api: TestClient, kind, body, field) -> None:
    status, answer = post(api, kind, body)
    assert status == 422
    assert answer["field"] == field and answer["error"]


def test_non_object_nan_and_malformed_bodies_answer_422(api: TestClient) -> None:
    status, answer = post(api, "workpiece", [1, 2])
    assert status == 422 and "error" in answer
    response = api.post(
        "/api/v1/solve/workpiece",
        content=b'{"nominal_work_mm": {"A": [NaN, 0, 0]}}',
        headers={"Content-Type": "application/json"},
    )
    assert response.status_code == 422
    assert response.json()["field"] == "nominal_work_mm.A[0]"
    response = api.post(
        "/api/v1/solve/workpiece", content=b"{oops", headers={"Content-Type": "application/json"}
    )
    assert response.status_code == 422 and "field" in response.json()


def test_files_come_as_base64_over_rest(api: TestClient, tmp_path: Path) -> None:
    body, _ = stationary_body(seed=1)
    body["flex"].pop("hole_centres_px")
    body["flex"]["image"] = "flex.png"
    status, answer = post(api, "stationary", body)
    assert status == 422
    assert answer["field"] == "flex.image" and "image_base64" in answer["error"]
    body["flex"].pop("image")
    body["flex"]["image_base64"] = base64.b64encode(b"no image").decode()
    status, answer = post(api, "stationary", body)
    assert (status, answer["field"]) == (422, "flex.image_base64")


@pytest.mark.parametrize("side", ["true", 1, [True], {}])
def test_face_side_is_a_boolean(api: TestClient, side: Any) -> None:
    body, c = stationary_body(seed=1)
    body["stationary"]["face_toward_camera"] = side
    status, answer = post(api, "stationary", body)
    assert (status, answer["field"]) == (422, "stationary.face_toward_camera")
    body["flex"]["face_toward_camera"] = body["stationary"]["face_toward_camera"] = True
    status, answer = post(api, "stationary", body)
    assert status == 200
    assert np.allclose(answer["T_base_sensor"], c.T_base_sensor, atol=1e-6)


def test_answers_carry_no_nan(api: TestClient) -> None:
    body, _ = accuracy_body(seed=5, n_products=3, n_points=2)
    response = api.post("/api/v1/solve/accuracy", json=body)
    assert response.status_code == 200
    json.loads(response.text, parse_constant=lambda c: pytest.fail(f"{c} in answer"))
    per_vector = response.json()["per_vector"]
    assert len(per_vector) == 2 * 3  # two points, three axes
    assert all(v["lilliefors_p"] is None for v in per_vector)


def test_msa_is_documented_in_openapi(api: TestClient) -> None:
    """``POST /solve/msa`` has its own operation, with the contract's two bodies and
    answers as schemas."""
    operation = api.get("/api/v1/openapi.json").json()["paths"]["/api/v1/solve/msa"]["post"]
    body = operation["requestBody"]["content"]["application/json"]["schema"]["oneOf"]
    assert [b["properties"]["study"]["const"] for b in body] == ["type1", "grr"]
    assert body[0]["required"] == ["study", "values_mm", "reference_mm", "tolerance_mm"]
    answer = operation["responses"]["200"]["content"]["application/json"]["schema"]["oneOf"]
    assert {"cg", "cgk", "capable"} <= set(answer[0]["properties"])
    assert {"ev_mm", "pv_mm", "ndc", "verdict"} <= set(answer[1]["properties"])
    assert set(operation["responses"]) >= {"200", "422", "503"}


def test_a_key_is_needed(api: TestClient) -> None:
    kind, body, _ = valid_solve(VALID_SOLVES[0])
    for headers in ({"X-API-Key": ""}, {"X-API-Key": "hvi_0_unknown"}):
        response = api.post(f"/api/v1/solve/{kind}", json=body, headers=headers)
        assert response.status_code == 401
        assert response.json()["field"] == "X-API-Key"


def _borrowed(app: Any) -> float:
    tokens: float = app.state.solve_limiter.borrowed_tokens
    return tokens


def test_solves_past_the_bound_answer_503(api: TestClient, monkeypatch: pytest.MonkeyPatch) -> None:
    """One solve at a time and one waiting: a third caller is told to retry, at once; the
    two admitted are solved."""
    gate = threading.Event()
    real = solve.solve_contract

    def held(*args: Any, **kwargs: Any) -> Any:
        gate.wait(120)
        return real(*args, **kwargs)

    app: Any = api.app
    monkeypatch.setattr(solve, "solve_contract", held)
    monkeypatch.setattr(solve, "WAITING", 1)
    monkeypatch.setattr(solve, "SOLVES", 1)
    if hasattr(app.state, "solve_limiter"):  # made by the tests before, of every core
        del app.state.solve_limiter
    kind, body, check = valid_solve(VALID_SOLVES[0])
    with ThreadPoolExecutor(2) as pool:
        admitted = [pool.submit(post, api, kind, body)]
        while not getattr(app.state, "solve_limiter", None) or not _borrowed(app):
            threading.Event().wait(0.01)
        admitted.append(pool.submit(post, api, kind, body))
        while not app.state.solve_limiter.statistics().tasks_waiting:
            threading.Event().wait(0.01)
        response = api.post(f"/api/v1/solve/{kind}", json=body)
        assert response.status_code == 503
        assert response.headers["Retry-After"]
        gate.set()
        for future in admitted:
            status, answer = future.result(timeout=120)
            assert status == 200
            check(answer)
    del app.state.solve_limiter
