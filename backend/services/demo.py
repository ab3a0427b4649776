"""The demo store ``hvi run`` prepares, so a new user watches the dashboard fill.

Idempotent, run on every start: the default (paper) station is imported if missing; each
sensor with no calibration in force is *commissioned* on the simulated cell of seed
:data:`LINE_SEED` (the cell the simulated line measures), as a technician commissions a
real station with the wizard, through the station's own capture procedures
(:mod:`backend.station.captures` on the driver of the simulator ``hvi run`` passes in) and
calibration sessions (:mod:`backend.services.sessions`), never from the simulator's truth:

1. the flexible sensor's hand-eye ``T_flange_sensor`` from the sphere's ten taught scans
   (section 3.1, Eq. 6-14, the contract's default method);
2. with two standard spheres, the robot calibration (``kind="robot"``,
   ``docs/robot_calibration.md``): a scan plan of both spheres from that hand-eye, its
   scans and the joint identification with the spheres' certified distance, as
   ``hvi sim study`` runs it;
3. each stationary sensor's ``T_base_sensor`` from one capture of the two-sided hole
   target at its calibration pose (section 3.2, Eq. 15-23: the holes found in both images
   by :func:`backend.station.captures.find_target_holes`, kept as their centres since the
   twenty images would swell the store, solved against the hand-eye and robot
   calibration in force at the capture's recorded joints).

Each solve is recorded as a calibration with its inputs, residuals and warnings and put in
force with the audited reason :data:`COMMISSION_REASON`; one line of progress per step
goes to ``progress`` (stdout by default: ``hvi run`` shows it). How long it takes and how
the line's products then read: ``docs/architecture.md``, "Processes".

A PLC key (for the simulated line), a quality key (its CMM samples, and the dashboard's
sign-in) and a technician key (the wizard's sign-in) are created once and kept in a keys
file beside the store (mode 0600). A later start finds the keys in that file and creates
nothing; a sensor whose calibration was replaced in the wizard keeps the wizard's.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session

from backend.engine.frames import as_nested_list
from backend.engine.robot_scan_plan import ScanPlan
from backend.services import calibrations, sessions, stations
from backend.services.cell import profile_json
from backend.services.keys import authenticate, create_key
from backend.settings import REPO_ROOT
from backend.station.captures import (
    ROBOT_SCANS,
    capture_robot_scans,
    capture_sphere_scans,
    capture_stationary,
    find_target_holes,
)
from backend.station.config import StationConfig, load_station
from backend.station.driver import StationDriver
from db.models import ApiKey, Calibration, Product, Sensor, Station

#: The audited reason of the calibrations the demo commissions.
COMMISSION_REASON = "commissioning of the simulated cell (hvi run)"
#: Who the demo's audit events and keys name.
WHO = "hvi run"
#: The demo's keys by role, and the names they are stored under.
KEY_NAMES = {"plc": "demo-plc", "quality": "demo-quality", "technician": "demo-technician"}
#: The simulated line's seed: the API's simulated cell (what the wizard calibrates) is
#: drawn from seed 0 too, so a calibration made in the wizard fits the line's products.
LINE_SEED = 0
#: The serials ``hvi sim line`` gives that seed's products (``SIM<seed>-<index>``).
LINE_SERIAL_PREFIX = f"SIM{LINE_SEED:03d}-"
#: Where :func:`prepare` says how the commissioning goes, one line a step.
Progress = Callable[[str], None]


class CommissioningDriver(StationDriver, Protocol):
    """A cell's driver that also tells the certified centre distance of two of its
    standard spheres (the robot calibration's scale), mm."""

    def certified_sphere_distance_mm(self, first: str, second: str) -> float: ...


#: Makes the driver of the simulated cell the demo commissions, ``(station, seed) ->
#: driver``: the simulator's (:class:`backend.sim.driver.SimDriver`), which ``hvi run``
#: passes; the services never import the simulator.
Simulator = Callable[[StationConfig, int], CommissioningDriver]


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
        The sensors commissioned now (a calibration solved and put in force).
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


def _say(line: str) -> None:
    """The default progress: one line to stdout at once (``hvi run`` shows it)."""
    print(line, flush=True)


def _seconds_since(started: float) -> str:
    return f"{time.perf_counter() - started:.1f} s"


def _activate(session: Session, calibration: Calibration) -> None:
    calibrations.activate(session, calibration.id, WHO, COMMISSION_REASON)


def _warned(calibration: Calibration) -> str:
    return f"; warnings: {'; '.join(calibration.warnings)}" if calibration.warnings else ""


def _commission_hand_eye(
    session: Session, station: str, driver: StationDriver, progress: Progress
) -> Calibration:
    """The flexible sensor's hand-eye (section 3.1, Eq. 9-14): the sphere's taught scans,
    their stripes in a ``flexible`` session, solved by the contract (default method)."""
    started = time.perf_counter()
    scans = capture_sphere_scans(driver)
    run = sessions.create_session(session, station, "flexible", {}, WHO)
    for scan in scans:
        body: dict[str, Any] = {
            "T_base_flange": as_nested_list(scan.T_base_flange),
            "motion": scan.motion,
            "profile_mm": profile_json(scan.profile_mm),
        }
        if scan.joints_deg is not None:
            body["joints_deg"] = [float(v) for v in scan.joints_deg]
        sessions.add_input(session, run.id, "sphere_scan", body, None)
    (made,) = sessions.solve_session(session, run.id, WHO)
    _activate(session, made)
    progress(
        f"  hand-eye (Eq. 9-14, {made.result['method']} method): {len(scans)} sphere scans, "
        f"residual RMS {made.residual_rms:.4f} mm; calibration {made.id} in force "
        f"({_seconds_since(started)}){_warned(made)}"
    )
    return made


def _plan_of(body: dict[str, Any]) -> ScanPlan:
    """The :class:`ScanPlan` a robot session keeps (``plan_robot_scans``' ``plan``)."""
    plan = body["plan"]
    return ScanPlan(
        joints_deg=np.asarray(plan["joints_deg"], dtype=float),
        spheres=list(plan["spheres"]),
        T_base_flange=np.asarray(plan["T_base_flange"], dtype=float),
        centre_sensor_mm=np.asarray(plan["centre_sensor_mm"], dtype=float),
        condition_number=float(plan["condition_number"]),
        noise_amplification=float(plan["noise_amplification"]),
        expected_flange_error_mm=float(plan["expected_flange_error_mm"]),
        candidates=int(plan["candidates"]),
    )


def _commission_robot(
    session: Session, station: str, driver: CommissioningDriver, progress: Progress
) -> Calibration:
    """The robot with the hand-eye, as ``hvi sim study`` does: a scan plan of
    both spheres from the hand-eye in force, the scans (sphere centres fitted to the
    stripes), identified in a ``robot`` session with the spheres' certified distance."""
    started = time.perf_counter()
    run = sessions.create_session(session, station, "robot", {}, WHO)
    plan = _plan_of(sessions.plan_robot_scans(session, run.id, ROBOT_SCANS, LINE_SEED).body)
    skipped: list[int] = []
    for scan in capture_robot_scans(driver, plan, skipped):
        body = {
            "sphere": scan.sphere,
            "joints_deg": [float(v) for v in scan.joints_deg],
            "centre_mm": [float(v) for v in scan.centre_sensor_mm],
        }
        sessions.add_robot_scan(session, run.id, body)
    first, second = driver.station.spheres[:2]
    distance = driver.certified_sphere_distance_mm(first.name, second.name)
    (made,) = sessions.solve_session(session, run.id, WHO, distance)
    _activate(session, made)
    progress(
        f"  robot (issue 9): {len(plan.spheres) - len(skipped)} of {len(plan.spheres)} planned "
        f"scans of {first.name} and {second.name}, certified distance {distance:.3f} mm, "
        f"residual RMS {made.residual_rms:.4f} mm, expected flange error "
        f"{made.result['expected_flange_error_mm']:.3f} mm; calibration {made.id} in force "
        f"({_seconds_since(started)}){_warned(made)}"
    )
    return made


def _commission_stationary(
    session: Session,
    station: str,
    driver: StationDriver,
    sensors: Sequence[str],
    progress: Progress,
) -> list[Calibration]:
    """Each stationary sensor (section 3.2, Eq. 15-23): the target held at its calibration
    pose, the holes found in both images, a ``stationary`` session solved against the
    hand-eye (and robot calibration) in force."""
    config = driver.station
    run = sessions.create_session(session, station, "stationary", {}, WHO)
    for name in sensors:
        started = time.perf_counter()
        capture = capture_stationary(driver, name)
        joints = driver.read_joints()
        holes = find_target_holes(config, [capture])[name]
        body = {
            "T_base_flange": as_nested_list(capture.T_base_flange),
            "joints_deg": [float(v) for v in joints],
            "flex": {"hole_centres_px": as_nested_list(holes.px_flex)},
            "stationary": {"hole_centres_px": as_nested_list(holes.px_stationary)},
        }
        sessions.add_input(session, run.id, "target_capture", body, name)
        progress(
            f"  {name}: target captured, {len(holes.px_flex)} + {len(holes.px_stationary)} "
            f"holes found ({_seconds_since(started)})"
        )
    started = time.perf_counter()
    made = sessions.solve_session(session, run.id, WHO)
    for calibration in made:
        _activate(session, calibration)
    worst = max(max(c.residuals.values()) for c in made)
    ids = f"{made[0].id}" if len(made) == 1 else f"{made[0].id}-{made[-1].id}"
    warned = "".join(_warned(c) for c in made)
    progress(
        f"  stationary sensors (Eq. 15-23): {len(made)} solved, reprojection RMS at most "
        f"{worst:.3f} px; calibration {ids} in force ({_seconds_since(started)}){warned}"
    )
    return made


def _commission(
    session: Session, missing: Sequence[Sensor], driver: CommissioningDriver, progress: Progress
) -> tuple[str, ...]:
    """Commission the ``missing`` sensors (those without a calibration in force) on the
    simulated cell of seed :data:`LINE_SEED`, as the wizard would: the hand-eye (with the
    robot when the station has two spheres) first, then the stationary sensors against it."""
    config = driver.station
    started = time.perf_counter()
    progress(
        f"commissioning the simulated cell (seed {LINE_SEED}): {len(missing)} sensors "
        "without a calibration in force"
    )
    made: list[str] = []
    for sensor in missing:
        if sensor.kind == "flexible":
            _commission_hand_eye(session, config.name, driver, progress)
            if len(config.spheres) >= 2:
                _commission_robot(session, config.name, driver, progress)
            made.append(sensor.name)
    stationary = [s.name for s in missing if s.kind == "stationary"]
    if stationary:
        _commission_stationary(session, config.name, driver, stationary, progress)
        made += stationary
    progress(f"commissioned {len(made)} sensors in {_seconds_since(started)}")
    return tuple(made)


def prepare(
    session: Session,
    keys_file: Path,
    simulator: Simulator,
    progress: Progress | None = None,
) -> DemoStore:
    """Make the store ready for the simulated line and the dashboard (idempotent): the
    default (paper) station imported, each sensor without a calibration in force commissioned on the
    simulated cell (the module's steps 1-3), the demo keys.

    Parameters
    ----------
    session : Session
        One transaction: the store is prepared whole or not at all (the keys file is
        written last, inside it).
    keys_file : Path
        Where the demo keys are read from and, when made, written (mode 0600).
    simulator : Simulator
        Makes the simulated cell the sensors are commissioned on (only if one lacks a
        calibration in force).
    progress : callable, optional
        Told one line per commissioning step; stdout if omitted.
    """
    config = load_station()
    imported = False
    if session.scalar(select(Station.id).where(Station.name == config.name)) is None:
        stations.import_station(session, stations.spec_from_config(config))
        imported = True
    station = stations.get_station(session, config.name)
    sensors = stations.sensors_of(session, station.id)
    missing = [s for s in sensors if calibrations.active_calibration_id(session, s.id) is None]
    calibrated: tuple[str, ...] = ()
    if missing:
        driver = simulator(config, LINE_SEED)
        calibrated = _commission(session, missing, driver, progress or _say)
    keys, created = _ensure_keys(session, keys_file)
    posted = session.scalar(
        select(func.count())
        .select_from(Product)
        .where(Product.station_id == station.id, Product.serial.startswith(LINE_SERIAL_PREFIX))
    )
    return DemoStore(config.name, imported, calibrated, keys, created, int(posted or 0))


def commission(
    session: Session, driver: CommissioningDriver, progress: Progress | None = None
) -> tuple[str, ...]:
    """Commission each sensor of the driver's station (the store's station of that name)
    without a calibration in force on the driver's cell, as :func:`prepare` does (the
    module's steps 1-3); the sensors commissioned. ``hvi sim month`` commissions its
    stations with it."""
    station = stations.get_station(session, driver.station.name)
    sensors = stations.sensors_of(session, station.id)
    missing = [s for s in sensors if calibrations.active_calibration_id(session, s.id) is None]
    return _commission(session, missing, driver, progress or _say) if missing else ()
