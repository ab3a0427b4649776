"""The demo store ``hvi run`` prepares, so a new user watches the dashboard fill.

Idempotent, run on every start: the default (paper) station is imported if missing; each
sensor with no calibration in force gets the cell drawing's design pose, activated and
audited; a PLC key (for the simulated line), a quality key (its CMM samples, and the
dashboard's sign-in) and a technician key (the wizard's sign-in) are created once and
kept in a keys file beside the store (mode 0600). A later start finds the keys in that
file and creates nothing; a sensor whose calibration was replaced in the wizard keeps the
wizard's.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from sqlalchemy import func, select
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session

from backend.services import calibrations, stations
from backend.services.keys import authenticate, create_key
from backend.settings import REPO_ROOT
from backend.station.config import StationConfig, load_station
from db.models import ApiKey, Product, Station

#: The audited reason of the design calibrations the demo puts in force.
DESIGN_REASON = "initial design calibration for the simulated cell"
#: Who the demo's audit events and keys name.
WHO = "hvi run"
#: The demo's keys by role, and the names they are stored under.
KEY_NAMES = {"plc": "demo-plc", "quality": "demo-quality", "technician": "demo-technician"}
#: The simulated line's seed: the API's simulated cell (what the wizard calibrates) is
#: drawn from seed 0 too, so a calibration made in the wizard fits the line's products.
LINE_SEED = 0
#: The serials ``hvi sim line`` gives that seed's products (``SIM<seed>-<index>``).
LINE_SERIAL_PREFIX = f"SIM{LINE_SEED:03d}-"


@dataclass(frozen=True)
class DemoStore:
    """What :func:`prepare` found or made.

    Attributes
    ----------
    station : str
        The station's name.
    imported : bool
        Whether the station was imported now.
    calibrated : tuple of str
        The sensors whose design calibration was put in force now.
    keys : dict
        The demo's key per role (``"plc"``, ``"quality"``, ``"technician"``).
    keys_created : bool
        Whether the keys were created now (else read back from the keys file).
    line_products : int
        The products the simulated line (seed :data:`LINE_SEED`) has posted to the store:
        the index its next start continues from, so no serial is posted twice.
    """

    station: str
    imported: bool
    calibrated: tuple[str, ...]
    keys: dict[str, str]
    keys_created: bool
    line_products: int


def keys_path(database_url: str) -> Path:
    """Where the demo keys are kept: beside an SQLite store, else in the repository's
    ``data/`` (a PostgreSQL store has no folder of its own)."""
    url = make_url(database_url)
    if url.get_backend_name() == "sqlite" and url.database and url.database != ":memory:":
        return Path(url.database).resolve().parent / "demo-keys.txt"
    return REPO_ROOT / "data" / "demo-keys.txt"


def _read_keys(path: Path) -> dict[str, str]:
    if not path.exists():
        return {}
    pairs = (line.split("=", 1) for line in path.read_text().splitlines() if "=" in line)
    return {role.strip(): key.strip() for role, key in pairs if not role.startswith("#")}


def _write_keys(path: Path, keys: dict[str, str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    text = "# The demo station's API keys, made by `hvi run`; anyone with them can post.\n"
    text += "".join(f"{role}={keys[role]}\n" for role in KEY_NAMES)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as file:
        file.write(text)
    os.chmod(path, 0o600)  # an existing file keeps its mode through O_CREAT


def _ensure_keys(session: Session, path: Path) -> tuple[dict[str, str], bool]:
    """The keys of ``path`` if each still authenticates with its role; else new ones."""
    kept = _read_keys(path)
    principals = {role: authenticate(session, kept.get(role, "")) for role in KEY_NAMES}
    if all(p is not None and p.role == role for role, p in principals.items()):
        return {role: kept[role] for role in KEY_NAMES}, False
    # The file is gone or stale: its secrets cannot be recovered, so the demo's earlier
    # keys are revoked rather than left valid and unknown.
    now = datetime.now(UTC)
    stale = select(ApiKey).where(ApiKey.name.in_(KEY_NAMES.values()), ApiKey.revoked_at.is_(None))
    for row in session.scalars(stale):
        row.revoked_at = now
    keys = {role: create_key(session, role, name)[1] for role, name in KEY_NAMES.items()}
    _write_keys(path, keys)
    return keys, True


def _ensure_design_calibrations(
    session: Session, station_id: int, config: StationConfig
) -> tuple[str, ...]:
    """Put the design pose in force for each sensor that has no calibration in force."""
    made = []
    for sensor in stations.sensors_of(session, station_id):
        if calibrations.active_calibration_id(session, sensor.id) is not None:
            continue
        calibration = calibrations.record_calibration(
            session,
            sensor,
            config.sensor(sensor.name).design_pose().tolist(),
            inputs={},
            result={},
            residuals=[],
            residual_rms=None,
            warnings=[],
            who=WHO,
        )
        calibrations.activate(session, calibration.id, WHO, DESIGN_REASON)
        made.append(sensor.name)
    return tuple(made)


def prepare(session: Session, keys_file: Path, config: StationConfig | None = None) -> DemoStore:
    """Make the store ready for the simulated line and the dashboard (idempotent).

    Parameters
    ----------
    session : Session
        One transaction: the store is prepared whole or not at all (the keys file is
        written last, inside it).
    keys_file : Path
        Where the demo keys are read from and, when made, written (mode 0600).
    config : StationConfig, optional
        The station; the simulator's default (paper) cell if omitted.
    """
    config = config or load_station()
    imported = False
    if session.scalar(select(Station.id).where(Station.name == config.name)) is None:
        stations.import_station(session, stations.spec_from_config(config))
        imported = True
    station = stations.get_station(session, config.name)
    calibrated = _ensure_design_calibrations(session, station.id, config)
    keys, created = _ensure_keys(session, keys_file)
    posted = session.scalar(
        select(func.count())
        .select_from(Product)
        .where(Product.station_id == station.id, Product.serial.startswith(LINE_SERIAL_PREFIX))
    )
    return DemoStore(config.name, imported, calibrated, keys, created, int(posted or 0))
