"""``/api/v1/docs`` and ``/api/v1/redoc`` work without internet: every script, style and
icon they load is the station's own, and each answers."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

#: The attributes of a page that load something.
_LOADS = re.compile(r"""(?:src|href|url)\s*[=:]\s*['"]([^'"]+)['"]""")


@pytest.mark.sqlite_only
@pytest.mark.parametrize(
    ("page", "scripts"),
    [
        ("/api/v1/docs", ["swagger-ui-bundle.js", "swagger-ui.css", "favicon.png"]),
        ("/api/v1/redoc", ["redoc.standalone.js", "favicon.png"]),
    ],
)
def test_docs_pages_load_only_the_stations_files(
    client: TestClient, page: str, scripts: list[str]
) -> None:
    response = client.get(page)
    assert response.status_code == 200
    html = response.text
    loaded = set(_LOADS.findall(html))
    assert "/api/v1/openapi.json" in html
    assert loaded, html
    assert not re.search(r"https?://|//[a-z]", html.replace("http://www.w3.org", ""))
    assert {url.rsplit("/", 1)[-1] for url in loaded} >= set(scripts)
    for url in loaded:
        assert url.startswith("/api/v1/"), url
        asset = client.get(url)
        assert asset.status_code == 200, url
        assert len(asset.content) > 1000, url
    if page.endswith("/docs"):
        assert '"validatorUrl": null' in html  # no badge fetched from the validator


@pytest.mark.sqlite_only
def test_the_favicon_and_the_document(client: TestClient) -> None:
    icon = client.get("/favicon.ico")
    assert icon.status_code == 200 and icon.content.startswith(b"\x89PNG")
    assert client.get("/api/v1/openapi.json").status_code == 200
    assert client.get("/api/v1/docs/assets/missing.js").status_code == 404
