"""Every operation declares the roles docs/api.md gives it, and the store's routes enforce them.

The roles are read from each route's ``caller(...)`` dependency; every route is called
without a key (401) and with a key of each role it does not admit (403).
"""

from __future__ import annotations

import importlib
import re
from typing import Any

import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient

from backend.services.keys import ROLES
from tests.api.conftest import auth

MODULES = {
    f"backend.api.routes.{name}"
    for name in (
        "stations", "products", "calibrations", "calibration_sessions", "cmm",
        "dashboards", "exports", "offsets", "robot_models", "drift_checks", "master_checks",
        "solve", "msa",
    )
}  # fmt: skip
#: Routes open to every caller, with or without a key.
OPEN = {"backend.api.routes.health"}
#: The cell's routes (``docs/wizard.md``): technicians drive it; its state is open.
CELL = "backend.api.routes.cell"

ADMIN, TECHNICIAN, QUALITY, PLC = "admin", "technician", "quality", "plc"
READERS = {ADMIN, TECHNICIAN, QUALITY}
CALIBRATE = {ADMIN, TECHNICIAN}
CMM = {ADMIN, QUALITY}
#: The role table of docs/api.md ("Keys and roles"), one operation a row; the cell's
#: routes as docs/wizard.md gives them. ``set()``: no key needed.
ROLE_TABLE: dict[tuple[str, str], set[str]] = {
    ("GET", "/health"): set(),
    # the contract's solve: stores nothing, but costs CPU (bounded per process)
    ("POST", "/solve/{kind}"): {*READERS, PLC},
    ("POST", "/solve/msa"): {*READERS, PLC},
    # POST /stations (import the YAML); GET /stations, GET /stations/{s}
    ("POST", "/stations"): {ADMIN},
    ("GET", "/stations"): {*READERS, PLC},
    ("GET", "/stations/{name}"): {*READERS, PLC},
    # calibration sessions, scans, captures, solve; activate; rollback
    ("POST", "/stations/{station}/calibration-sessions"): CALIBRATE,
    ("POST", "/calibration-sessions/{session_id}/sphere-scans"): CALIBRATE,
    ("POST", "/calibration-sessions/{session_id}/target-captures"): CALIBRATE,
    ("POST", "/calibration-sessions/{session_id}/robot-plan"): CALIBRATE,
    ("POST", "/calibration-sessions/{session_id}/robot-scans"): CALIBRATE,
    ("POST", "/calibration-sessions/{session_id}/solve"): CALIBRATE,
    ("POST", "/calibrations/{calibration_id}/activate"): CALIBRATE,
    ("POST", "/stations/{station}/sensors/{sensor}/rollback"): CALIBRATE,
    # read calibrations, sessions, history, difference
    ("GET", "/calibrations/{calibration_id}"): READERS,
    ("GET", "/calibration-sessions/{session_id}"): READERS,
    ("GET", "/stations/{station}/sensors/{sensor}/calibrations"): READERS,
    ("GET", "/calibrations/diff"): READERS,
    # the robot layer: list, one, preview of back to nominal; activate, rollback, nominal
    ("GET", "/stations/{station}/robot-models"): READERS,
    ("GET", "/stations/{station}/robot-models/{robot_model_id}"): READERS,
    ("GET", "/stations/{station}/robot-models/nominal-preview"): READERS,
    ("POST", "/stations/{station}/robot-models/{robot_model_id}/activate"): CALIBRATE,
    ("POST", "/stations/{station}/robot-models/rollback"): CALIBRATE,
    ("POST", "/stations/{station}/robot-models/nominal"): CALIBRATE,
    # POST /products/{serial}/measurements; GET /products/{serial}
    ("POST", "/products/{serial}/measurements"): {PLC},
    ("GET", "/products/{serial}"): READERS,
    # CMM import, offset sets (compute, activate), exports
    ("POST", "/stations/{station}/cmm-results"): CMM,
    ("POST", "/stations/{station}/offset-sets"): CMM,
    ("POST", "/offset-sets/{offset_set_id}/activate"): CMM,
    ("GET", "/exports/{station}/products.csv"): CMM,
    ("GET", "/exports/{station}/products.dfq"): CMM,
    # dashboards, read offset sets (/me: who signs in to the dashboard, the same readers)
    **{
        ("GET", f"/dashboards/{{station}}/{view}"): READERS
        for view in (
            "points",
            "correlation",
            "trend",
            "context",
            "window",
            "products",
            "overview",
            "individuals",
            "vector",
            "change-points",
            "events",
        )
    },
    ("GET", "/dashboards/me"): READERS,
    # the SPC alarm list: the readers and the line (the PLC bridge)
    ("GET", "/dashboards/{station}/alarms"): {*READERS, PLC},
    ("GET", "/stations/{station}/offset-sets"): READERS,
    # drift checks: the PLC bridge and the technician check, the technician applies
    ("GET", "/stations/{station}/drift-checks/plan"): {*READERS, PLC},
    ("POST", "/stations/{station}/drift-checks"): {*CALIBRATE, PLC},
    ("GET", "/stations/{station}/drift-checks"): {*READERS, PLC},
    ("GET", "/stations/{station}/drift-checks/{check_id}"): {*READERS, PLC},
    ("POST", "/stations/{station}/drift-checks/{check_id}/apply"): CALIBRATE,
    # master-part checks: the technician records the reference; the PLC bridge and the
    # technician check, the technician applies
    ("POST", "/stations/{station}/master-checks/reference"): CALIBRATE,
    ("GET", "/stations/{station}/master-checks/reference"): {*READERS, PLC},
    ("POST", "/stations/{station}/master-checks"): {*CALIBRATE, PLC},
    ("GET", "/stations/{station}/master-checks"): {*READERS, PLC},
    ("GET", "/stations/{station}/master-checks/{check_id}"): {*READERS, PLC},
    ("POST", "/stations/{station}/master-checks/{check_id}/apply"): CALIBRATE,
    ("GET", "/offset-sets/{offset_set_id}"): READERS,
    # MSA studies over stored products: create, list, read one
    ("POST", "/stations/{station}/msa-studies"): READERS,
    ("GET", "/stations/{station}/msa-studies"): READERS,
    ("GET", "/stations/{station}/msa-studies/{study_id}"): READERS,
    # the cell
    ("GET", "/cell/state"): set(),
    **{
        (method, f"/cell/{route}"): CALIBRATE
        for method, route in (
            ("POST", "connect"),
            ("POST", "move"),
            ("POST", "capture/profile"),
            ("POST", "capture/image"),
            ("GET", "scan-plan"),
            ("GET", "target-plan"),
            ("POST", "robot-scans"),
            ("GET", "robot-scans/{run}"),
            ("POST", "offline"),
            ("POST", "simulated"),
            ("POST", "target-drafts"),
            ("POST", "target-drafts/preview"),
            ("POST", "target-drafts/record"),
        )
    },
}


def _roles(route: APIRoute) -> set[str]:
    """The roles of a route's ``caller(...)`` dependency; ``set()`` if it declares none."""
    names = [getattr(d.call, "__name__", "") for d in route.dependant.dependencies]
    callers = [n for n in names if n.startswith("caller_")]
    assert len(callers) <= 1, f"{route.path} declares roles twice"
    return set(callers[0].removeprefix("caller_").split("_")) if callers else set()


def _declared(modules: set[str]) -> dict[tuple[str, str], set[str]]:
    found = {}
    for name in modules:
        for route in importlib.import_module(name).router.routes:
            assert isinstance(route, APIRoute)
            for method in route.methods or ():
                found[(method, route.path)] = _roles(route)
    return found


def _routes() -> list[tuple[str, str, set[str]]]:
    found = []
    for (method, template), roles in _declared(MODULES).items():
        assert roles, f"{template} declares no roles"
        found.append((method, "/api/v1" + re.sub(r"\{[^}]+\}", "1", template), roles))
    return sorted(found)


ROUTES = _routes()


@pytest.mark.sqlite_only
def test_every_operation_has_the_documented_roles(client: TestClient) -> None:
    """The routers declare exactly the role table, and the OpenAPI document has exactly
    its operations (the HTML page aside)."""
    assert _declared(MODULES | OPEN | {CELL}) == ROLE_TABLE
    document = client.get("/api/v1/openapi.json").json()
    operations = {
        (method.upper(), path.removeprefix("/api/v1"))
        for path, item in document["paths"].items()
        for method in item
    }
    assert operations == set(ROLE_TABLE)


# Roles are decided before a route touches the store, so one backend covers them.
@pytest.mark.sqlite_only
@pytest.mark.parametrize(("method", "path", "roles"), ROUTES)
def test_roles_are_enforced(
    client: TestClient,
    keys: dict[str, str],
    method: str,
    path: str,
    roles: set[str],
) -> None:
    kwargs: dict[str, Any] = {}
    assert client.request(method, path, **kwargs).status_code == 401
    for role in set(ROLES) - roles:
        response = client.request(method, path, headers=auth(keys[role]), **kwargs)
        assert response.status_code == 403, (role, response.text)
    for role in roles:
        response = client.request(method, path, headers=auth(keys[role]), **kwargs)
        assert response.status_code not in {401, 403}, (role, response.text)
