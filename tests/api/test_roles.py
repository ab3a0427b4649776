"""Every route of the store's routers declares the roles it admits, and enforces them.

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
        "dashboards", "exports", "offsets",
    )
}  # fmt: skip


def _routes() -> list[tuple[str, str, set[str]]]:
    found = []
    for name in MODULES:
        router = importlib.import_module(name).router
        for route in router.routes:
            assert isinstance(route, APIRoute)
            names = [getattr(d.call, "__name__", "") for d in route.dependant.dependencies]
            callers = [n for n in names if n.startswith("caller_")]
            assert len(callers) == 1, f"{route.path} declares no roles"
            roles = set(callers[0].removeprefix("caller_").split("_"))
            path = "/api/v1" + re.sub(r"\{[^}]+\}", "1", route.path)
            for method in route.methods or ():
                found.append((method, path, roles))
    return sorted(found)


ROUTES = _routes()


def test_every_store_route_is_covered() -> None:
    assert len(ROUTES) >= 25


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
