"""Browser fixtures: the station's API on a live 127.0.0.1 port and Debian's Chromium.

Chromium is driven by Playwright with the launch arguments of DESIGN.md ("Testing in a
real browser"); ``playwright install`` cannot download a browser here, so a machine
without ``/usr/bin/chromium`` FAILS the browser tests (``make test`` installs it).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import httpx
import pytest
from playwright.sync_api import Browser, Page, expect, sync_playwright

from backend.api.main import create_app
from backend.settings import REPO_ROOT, Settings
from db.migrate import upgrade
from tests.utils.browser import CHROMIUM, CHROMIUM_ARGS
from tests.utils.servers import serve

SCREENSHOTS = REPO_ROOT / "artifacts" / "screenshots" / "dashboard"
#: Generous: two shared cores, Chromium rendering WebGL in software, and plotly.js (3.5 MB)
#: parsed in the background after sign-in took over 30 s once under a load average of 8.
TIMEOUT_MS = 90_000
#: Playwright's assertions wait 5 s by default, their own timeout beside the context's:
#: a loaded machine renders viser's first frame slower than that.
expect.set_options(timeout=TIMEOUT_MS)


@dataclass
class LiveServer:
    """The API served by uvicorn in a thread; ``app`` is the FastAPI app it serves."""

    url: str
    app: Any

    def client(self, key: str) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers={"X-API-Key": key}, timeout=60.0)


@pytest.fixture(scope="module")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """The station's API on a fresh migrated SQLite store, on a free port."""
    url = f"sqlite:///{tmp_path_factory.mktemp('dashboard') / 'hvi.db'}"
    upgrade(url)
    app = create_app(Settings(DATABASE_URL=url))  # type: ignore[call-arg]
    for base in serve(app):
        yield LiveServer(url=base, app=app)
    app.state.engine.dispose()


def launch_chromium(playwright: Any) -> Browser:
    """Debian's Chromium, headless, with DESIGN.md's arguments; fails when it is missing."""
    if not CHROMIUM.exists():
        pytest.fail(
            f"{CHROMIUM} is missing: the browser tests need Debian's chromium; "
            "`make test` installs it (apt-get install chromium)",
            pytrace=False,
        )
    browser: Browser = playwright.chromium.launch(
        executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS
    )
    return browser


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with sync_playwright() as playwright:
        chromium = launch_chromium(playwright)
        yield chromium
        chromium.close()


@pytest.fixture
def page(browser: Browser) -> Iterator[Page]:
    context = browser.new_context(viewport={"width": 1400, "height": 1000}, accept_downloads=True)
    context.set_default_timeout(TIMEOUT_MS)
    tab = context.new_page()
    yield tab
    context.close()
