"""The wizard's fixtures: the station's API over a simulated cell, a technician key, and the
wizard's viser server pointed at that API, all on free 127.0.0.1 ports.

The store holds the station with its design poses in force (a commissioned cell). The
simulated cell renders its cameras at half resolution (same optics) with 4x
supersampling, and the store's station is imported from the same configuration, so solves
use the intrinsics the images were made with.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
import viser

from backend.api.main import create_app
from backend.services import stations
from backend.services.cell import CellService
from backend.services.keys import create_key
from backend.settings import REPO_ROOT, Settings
from backend.sim.cell import SimParams
from backend.sim.driver import SimDriver
from backend.station.config import load_station
from db.migrate import upgrade
from db.session import transaction
from frontend.wizard.app import Wizard
from tests.utils.seed import put_all_in_force
from tests.utils.servers import free_port, serve

SCREENSHOTS = REPO_ROOT / "artifacts" / "screenshots" / "wizard"
STATION = load_station().with_image_scale(0.5)
PARAMS = SimParams(image_supersample=4)
SEED = 11


@dataclass
class Station:
    """The API's URL, its app, the simulated cell and one key per role used."""

    url: str
    app: Any
    cell: CellService
    keys: dict[str, str]


#: The reason of the calibrations in force before the wizard runs.
DESIGN_REASON = "commissioning: the cell drawing's design poses"


def seed_design_calibrations(app: Any) -> None:
    """Import the station and put its design poses in force, as a commissioned cell has
    some calibration in force (the review then compares old against new)."""
    with transaction(app.state.sessionmaker) as session:
        station = stations.import_station(session, stations.spec_from_config(STATION))
        put_all_in_force(
            session,
            station.id,
            lambda name: STATION.sensor(name).design_pose(),
            who="commissioning",
            reason=DESIGN_REASON,
        )


@contextmanager
def running_station(directory: Path) -> Iterator[Station]:
    """The API on a fresh store in ``directory``, over a fresh simulated cell."""
    url = f"sqlite:///{directory / 'hvi.db'}"
    upgrade(url)
    app = create_app(Settings(DATABASE_URL=url))  # type: ignore[call-arg]
    cell = CellService(SimDriver(STATION, SEED, PARAMS), "simulated", SimDriver)
    app.state.cell = cell
    with transaction(app.state.sessionmaker) as session:
        keys = {
            role: create_key(session, role, name=f"{role}-wizard-test")[1]
            for role in ("technician", "quality")
        }
    seed_design_calibrations(app)
    try:
        for base in serve(app):
            yield Station(base, app, cell, keys)
    finally:
        app.state.engine.dispose()


@pytest.fixture(scope="module")
def station(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Station]:
    with running_station(tmp_path_factory.mktemp("wizard")) as running:
        yield running


@pytest.fixture(scope="module")
def wizard_url(station: Station) -> Iterator[str]:
    """The wizard's viser server, talking to ``station``'s API."""
    from frontend.wizard.app import serve as serve_wizard

    port = free_port()
    server = serve_wizard("127.0.0.1", port, station.url)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.stop()


#: What the wizard told the technician: ``(level, title, body)`` per note.
Notes = list[tuple[str, str, str]]


@pytest.fixture(scope="module")
def server() -> Iterator[viser.ViserServer]:
    """A viser server for wizards driven in process (no browser)."""
    viewer = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield viewer
    viewer.stop()


def new_wizard(server: viser.ViserServer, url: str) -> tuple[Wizard, Notes]:
    """A fresh wizard on ``server`` (its GUI and scene cleared) for the API at ``url``."""
    server.gui.reset()
    server.scene.reset()
    notes: Notes = []
    wizard = Wizard(server.gui, server.scene, lambda *note: notes.append(note), url, poll_s=3600.0)
    return wizard, notes


def connected_wizard(server: viser.ViserServer, station: Station) -> tuple[Wizard, Notes]:
    """A fresh wizard signed in with the technician key, at step 1."""
    wizard, notes = new_wizard(server, station.url)
    wizard.start.gui.key_in.value = station.keys["technician"]  # type: ignore[misc]
    wizard._action("Connecting", wizard.start.connect)
    assert wizard.state.step == 1, notes
    return wizard, notes


def calibration_history(station: Station, sensor: str) -> dict[str, Any]:
    """The API's calibration history of ``sensor`` (calibrations and events)."""
    with httpx.Client(
        base_url=f"{station.url}/api/v1", headers={"X-API-Key": station.keys["quality"]}
    ) as api:
        answer: dict[str, Any] = api.get(
            f"/stations/{STATION.name}/sensors/{sensor}/calibrations"
        ).json()
    return answer
