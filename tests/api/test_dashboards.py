"""The dashboard views of ``/dashboards`` (backend/services/dashboard_views.py).

On SQLite and PostgreSQL. Products are posted through the ingest route with seeded
deviations from the synthetic station's truth, so every number has an exact answer:
the window of a product range or of a calibration in force in two periods, the I-chart's
centre and limits, one vector against its CMM results (checked against numpy and
statsmodels), the overview's counts and warnings; then every refusal and role.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from statsmodels.stats.diagnostic import lilliefors

from backend.services import calibrations
from backend.services.keys import create_key
from db.session import transaction
from tests.api.conftest import factory_of
from tests.services.station_builder import FLEXIBLE, POINTS, STATIONARY, readings, station_yaml
from tests.services.station_builder import truth as station_truth
from tests.utils.seed import put_in_force

STATION = "test_cell"
BASE = f"/api/v1/dashboards/{STATION}"
START = datetime(2026, 3, 1, tzinfo=UTC)
EVERY = timedelta(hours=2)
N = 20
#: The hybrid reads P01 this much more than the CMM does (mm).
BIAS = np.array([0.2, -0.1, 0.05])
NOMINAL = {p[0]: np.array(p[2]) for p in POINTS}


def serial(i: int) -> str:
    return f"SN{i:03d}"


@dataclass
class Store:
    client: TestClient
    keys: dict[str, str]
    deviation: dict[int, dict[str, np.ndarray]]
    s3: tuple[int, int]

    def get(self, path: str, role: str = "quality", **params: Any) -> Any:
        response = self.client.get(
            f"{BASE}/{path}", params=params, headers={"X-API-Key": self.keys[role]}
        )
        return response


def _calibrate(client: TestClient, name: str, age_days: float | None = None) -> int:
    t = station_truth()
    poses = {FLEXIBLE: t.T_flange_sensor, **t.T_base_sensor}
    age = None if age_days is None else timedelta(days=age_days)
    with transaction(factory_of(client)) as session:
        return put_in_force(
            session, STATION, name, poses[name], who="seed", reason="truth", age=age
        )


def _activate(client: TestClient, calibration_id: int) -> None:
    with transaction(factory_of(client)) as session:
        calibrations.activate(session, calibration_id, "seed", "back to the first")


@pytest.fixture
def store(client: TestClient) -> Store:
    """20 products: S3 calibration a for 0-9, b for 10-14, a again for 15-19; P02 y
    +0.8 mm on the last five; P01 x 1.4 mm (NOK) on product 3; CMM results for 0-7."""
    with transaction(factory_of(client)) as session:
        keys = {
            role: create_key(session, role, name=f"{role} key")[1]
            for role in ("admin", "quality", "technician", "plc")
        }
    response = client.post(
        "/api/v1/stations",
        content=station_yaml(STATION),
        headers={"X-API-Key": keys["admin"], "Content-Type": "application/yaml"},
    )
    assert response.status_code == 201, response.text
    made = {
        name: _calibrate(client, name, age_days=120 if name == "S4" else None)
        for name in (FLEXIBLE, *STATIONARY)
    }
    first_s3 = made["S3"]
    t = station_truth()
    rng = np.random.default_rng(5)
    deviation: dict[int, dict[str, np.ndarray]] = {}
    second_s3 = 0
    for i in range(N):
        if i == 10:
            second_s3 = _calibrate(client, "S3")
        if i == 15:
            _activate(client, first_s3)
        dev = {name: rng.normal(0.0, 0.05, 3) for name in ("P01", "P02", "P03")}
        if i == 3:
            dev["P01"][0] = 1.4
        if i >= N - 5:
            dev["P02"][1] += 0.8
        deviation[i] = dev
        body = {
            "station": STATION,
            "cycle": 1,
            "measured_at": (START + i * EVERY).isoformat(),
            "readings": readings(
                t, {k: (float(v[0]), float(v[1]), float(v[2])) for k, v in dev.items()}
            ),
        }
        response = client.post(
            f"/api/v1/products/{serial(i)}/measurements",
            json=body,
            headers={"X-API-Key": keys["plc"]},
        )
        assert response.status_code == 201, response.text
    noise = np.random.default_rng(6).normal(0.0, 0.03, (8, 3))
    lines = ["serial,point,x,y,z"]
    for i in range(8):
        for name, nominal in NOMINAL.items():
            cmm = nominal + deviation[i].get(name, np.zeros(3))
            if name == "P01":
                cmm = cmm - BIAS + noise[i]
            lines.append(f"{serial(i)},{name}," + ",".join(repr(float(v)) for v in cmm))
    response = client.post(
        f"/api/v1/stations/{STATION}/cmm-results?format=csv",
        content="\n".join(lines) + "\n",
        headers={"X-API-Key": keys["quality"], "Content-Type": "text/plain"},
    )
    assert response.status_code == 201, response.text
    return Store(client, keys, deviation, (first_s3, second_s3))


def test_window_of_products_and_calibration_periods(store: Store) -> None:
    w = store.get("window", first_serial=serial(4), last_serial=serial(9)).json()
    assert w["products"] == 6 and w["other"] == 0 and not w["empty"]
    assert datetime.fromisoformat(w["start"]) == START + 4 * EVERY
    assert datetime.fromisoformat(w["end"]) == START + 9 * EVERY + timedelta(microseconds=1)
    first, second = store.s3
    # Calibration a was in force twice: its window spans both periods and holds b's five.
    w = store.get("window", calibration=first).json()
    assert (w["products"], w["other"]) == (N, 5)
    w = store.get("window", calibration=second).json()
    assert (w["products"], w["other"]) == (5, 0)
    assert datetime.fromisoformat(w["start"]) == START + 10 * EVERY
    # Filters intersect: b's period and a time range that ends inside it.
    w = store.get("window", calibration=second, end=(START + 12 * EVERY).isoformat()).json()
    assert w["products"] == 2
    w = store.get("window", calibration=second, end=(START + 2 * EVERY).isoformat()).json()
    assert w["empty"] and w["products"] == 0
    w = store.get("window", start=(START + 2 * EVERY).isoformat()).json()
    assert w["products"] == N - 2

    context = store.get("context").json()
    assert [p["name"] for p in context["points"]] == [p[0] for p in POINTS]
    s3 = [(c["id"], c["active"]) for c in context["calibrations"] if c["sensor"] == "S3"]
    assert s3 == [(first, True), (second, False)]
    assert context["products"] == N
    assert datetime.fromisoformat(context["first_measured_at"]) == START
    outline = np.array(context["panel"]["outline_mm"])
    for nominal in NOMINAL.values():
        assert outline[:, 0].min() < nominal[0] < outline[:, 0].max()
        assert outline[:, 1].min() < nominal[1] < outline[:, 1].max()
    assert context["offset_sets"] == []


def test_individuals_vector_overview_products(store: Store) -> None:
    y = np.array([store.deviation[i]["P02"][1] for i in range(N)])
    ind = store.get("individuals", point="P02", axis="y").json()
    assert ind["n"] == N and not ind["truncated"]
    assert ind["deviation_mm"] == pytest.approx(y.tolist(), abs=1e-9)
    assert ind["serials"] == [serial(i) for i in range(N)]
    moving = np.abs(np.diff(y)).mean()
    assert ind["centre_mm"] == pytest.approx(y.mean(), abs=1e-9)
    assert ind["moving_range_mm"] == pytest.approx(moving, abs=1e-9)
    assert ind["ucl_mm"] == pytest.approx(y.mean() + 3 * moving / 1.128, abs=1e-9)
    assert ind["lcl_mm"] == pytest.approx(y.mean() - 3 * moving / 1.128, abs=1e-9)
    assert ind["tolerance_mm"] == 1.0
    latest = store.get("individuals", point="P02", axis="y", limit=6).json()
    assert latest["n"] == N and latest["truncated"]
    assert latest["serials"] == [serial(i) for i in range(N - 6, N)]
    assert latest["centre_mm"] == pytest.approx(y[-6:].mean(), abs=1e-9)
    assert latest["moving_range_mm"] == pytest.approx(np.abs(np.diff(y[-6:])).mean(), abs=1e-9)

    vec = store.get("vector", point="P01", axis="x").json()
    hybrid = np.array([store.deviation[i]["P01"][0] for i in range(8)])
    cmm = hybrid - BIAS[0] + np.random.default_rng(6).normal(0.0, 0.03, (8, 3))[:, 0]
    assert vec["n"] == 8 and vec["serials"] == [serial(i) for i in range(8)]
    assert vec["hybrid_mm"] == pytest.approx(hybrid.tolist(), abs=1e-9)
    assert vec["cmm_mm"] == pytest.approx(cmm.tolist(), abs=1e-9)
    assert vec["correlation"] == pytest.approx(np.corrcoef(hybrid, cmm)[0, 1], abs=1e-9)
    slope, intercept = np.polyfit(cmm, hybrid, 1)
    assert vec["slope"] == pytest.approx(slope, abs=1e-9)
    assert vec["intercept_mm"] == pytest.approx(intercept, abs=1e-9)
    d = hybrid - cmm
    assert vec["mean_deviation_mm"] == pytest.approx(d.mean(), abs=1e-9)
    assert vec["mean_deviation_mm"] == pytest.approx(BIAS[0], abs=0.03)
    assert vec["std_deviation_mm"] == pytest.approx(d.std(ddof=1), abs=1e-9)
    d_stat, p_value = lilliefors(d, dist="norm", pvalmethod="table")
    assert vec["lilliefors_d"] == pytest.approx(d_stat, abs=1e-9)
    assert vec["lilliefors_p"] == pytest.approx(p_value, abs=1e-9)
    # The dashboard's correlation route agrees on the same vector.
    by_vector = {
        (v["point"], v["axis"]): v
        for v in store.client.get(
            f"/api/v1/dashboards/{STATION}/correlation",
            headers={"X-API-Key": store.keys["quality"]},
        ).json()["per_vector"]
    }
    assert by_vector[("P01", "x")]["correlation"] == pytest.approx(vec["correlation"], abs=1e-9)
    none = store.get("vector", point="P01", axis="x", start=(START + 9 * EVERY).isoformat())
    assert none.json()["n"] == 0 and none.json()["correlation"] is None

    o = store.get("overview", recent=5).json()
    assert (o["products"], o["ok"], o["nok"]) == (N, N - 1, 1)
    assert o["ok_rate"] == pytest.approx((N - 1) / N)
    assert [p["serial"] for p in o["latest"]] == [serial(i) for i in range(N - 1, N - 11, -1)]
    kinds = sorted((w["kind"], w["sensor"] or w["point"], w["axis"]) for w in o["warnings"])
    assert kinds == [("calibration_age", "S4", None), ("drift", "P02", "y")]
    age = {c["sensor"]: c for c in o["calibrations"]}["S4"]
    assert age["too_old"] and age["age_days"] == pytest.approx(120, abs=0.01)
    o = store.get("overview", recent=5, max_calibration_age_days=200).json()
    assert [w["kind"] for w in o["warnings"]] == ["drift"]
    o = store.get("overview", recent=11).json()  # fewer than 2 x 11 products: no drift test
    assert [w["kind"] for w in o["warnings"]] == ["calibration_age"]
    assert o["offset_set"] is None

    products = store.get("products", limit=3).json()
    assert products["count"] == N
    assert [p["serial"] for p in products["data"]] == [serial(19), serial(18), serial(17)]
    rows = store.get("products", cmm_only="true", limit=100).json()
    assert rows["count"] == 8 and all(p["cmm"] for p in rows["data"])
    nok = {p["serial"]: p for p in store.get("products", limit=100).json()["data"]}
    assert nok[serial(3)]["nok_points"] == 1 and not nok[serial(3)]["ok"]
    assert nok[serial(4)]["nok_points"] == 0 and nok[serial(4)]["ok"]


def test_refusals_and_roles(store: Store) -> None:
    def refused(path: str, field: str, status: int = 422, **params: Any) -> None:
        response = store.get(path, **params)
        assert response.status_code == status, response.text
        assert response.json()["field"] == field, response.text

    refused("window", "first_serial", first_serial="SN999")
    refused("window", "last_serial", last_serial="SN999")
    refused("window", "last_serial", first_serial=serial(9), last_serial=serial(2))
    refused("window", "end", start=START.isoformat(), end=START.isoformat())
    refused("window", "calibration", calibration=9999)
    refused("window", "calibration", calibration=0)
    refused("window", "offset_set", offset_set=9999)
    refused("window", "start", start="yesterday")
    refused("individuals", "point", point="P99")
    refused("individuals", "point")
    refused("individuals", "axis", point="P01", axis="w")
    refused("individuals", "limit", point="P01", limit=1)
    refused("vector", "point", point="P99")
    refused("overview", "max_calibration_age_days", max_calibration_age_days=0)
    refused("overview", "recent", recent=1)
    refused("products", "limit", limit=0)
    assert (
        store.client.get(
            "/api/v1/dashboards/ghost/context", headers={"X-API-Key": store.keys["quality"]}
        ).status_code
        == 404
    )

    me = store.client.get("/api/v1/dashboards/me", headers={"X-API-Key": store.keys["quality"]})
    assert me.json() == {"name": "quality key", "role": "quality"}
    assert store.client.get("/api/v1/dashboards/me").status_code == 401
    for role, status in (("admin", 200), ("technician", 403), ("plc", 403)):
        response = store.client.get(
            "/api/v1/dashboards/me", headers={"X-API-Key": store.keys[role]}
        )
        assert response.status_code == status, role
    for path in ("context", "window", "overview", "products", "individuals?point=P01"):
        assert store.client.get(f"{BASE}/{path}").status_code == 401
        assert store.get(path.split("?")[0], role="plc", point="P01").status_code == 403
        assert store.get(path.split("?")[0], role="technician", point="P01").status_code == 200


def test_change_points_over_rest(store: Store) -> None:
    # 20 products: too few for the test's 200-product reference; S3's count starts again
    # at its last calibration change (calibration a again from product 15)
    answer = store.get("change-points", series=10)
    assert answer.status_code == 200, answer.text
    body = answer.json()
    assert body["station"] == STATION and body["changed"] == []
    assert body["limits"]["reference_products"] == 200 and body["limits"]["k"] == 0.5
    sensors = {s["sensor"]: s for s in body["sensors"]}
    assert set(sensors) == {FLEXIBLE, *STATIONARY}
    for name, s in sensors.items():
        assert s["status"] == "not enough products"
        assert s["upper"] == [] and s["changed_from"] is None and s["shift_mm"] is None
        first = 15 if name == "S3" else 0
        assert s["products"] == N - first
        assert s["first"]["serial"] == serial(first)
        assert datetime.fromisoformat(s["first"]["measured_at"]) == START + first * EVERY
    assert sensors["S3"]["calibration_id"] == store.s3[0]


def test_change_points_refusals(store: Store) -> None:
    for series, field in ((0, "series"), ("many", "series"), (50_001, "series")):
        response = store.get("change-points", series=series)
        assert response.status_code == 422, response.text
        assert response.json()["field"] == field
    response = store.client.get(
        "/api/v1/dashboards/ghost/change-points", headers={"X-API-Key": store.keys["quality"]}
    )
    assert response.status_code == 404 and response.json()["field"] == "station"
    assert store.client.get(f"{BASE}/change-points").status_code == 401
    assert store.get("change-points", role="plc").status_code == 403
