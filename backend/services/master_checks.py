"""Master-part checks: a master part watches the stationary sensors (beyond the paper).

A master part (reference part, *Meisterteil*) is a part kept for the purpose, whose
geometry does not change. Right after commissioning the cell measures it
(:func:`record_reference`, a few loads) and the station keeps its points in the robot
base frame, as the calibrations then in force placed them (:class:`~db.models.
MasterReference`). A later check (:func:`run_master_check`, at shift start, between
products) measures it again, one or more loads, through the calibrations in force, and
the engine (:mod:`backend.engine.master_check`) estimates each stationary sensor's motion
since the reference: the master's seating from the flexible points (the robot, which the
drift checks keep on the spheres, fixes the gauge), then per sensor the rigid motion of
what is left at its points, in the directions they fix. Each check is stored
(:class:`~db.models.MasterCheckRow`) with its deviations, residuals, verdict against the
station's limit and the proposed update: for each sensor out of the limit and plausible,
its ``T_base_sensor`` moved back by the motion.

Putting an update in force (:func:`apply_master_update`) is audited like any calibration:
per sensor a stationary calibration (``inputs``: the check, the reference and the parent
calibration) recorded and activated with who and why. A station configured so
(``master_check.auto_apply`` in its YAML, :class:`~backend.station.config.
MasterCheckConfig`) applies a plausible update of a check that is out by itself. A motion
beyond the bounds (a knock: the change-point alarm's and a technician's business) is never
applied; the check raises an alarm naming the sensor instead, and the other sensors'
plausible updates still go in force.

Every function takes a session and ids, no HTTP: the REST routes and ``hvi sim month``
call the same ones.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.engine.errors import InputError
from backend.engine.frames import as_nested_list, parse_pose
from backend.engine.judging import ReadingError, judge_product
from backend.engine.master_check import reference_from_loads, solve_master_check
from backend.services import calibrations, robot_models
from backend.services.errors import ConflictError, InvalidError
from backend.services.rows import get_row
from backend.services.stations import sensors_of
from backend.station.config import MasterCheckConfig, StationConfig, station_from_dict
from db.models import MasterCheckRow, MasterReference, Sensor, Station, utcnow

log = logging.getLogger(__name__)

#: Most loads one reference or check takes.
MAX_LOADS = 20


def _station(session: Session, station_id: int) -> Station:
    return get_row(session, Station, station_id, "station", "station")


def config_of(station: Station) -> MasterCheckConfig:
    """The station's master-check settings (its YAML's ``master_check``, else the defaults)."""
    return station_from_dict(station.config).master_check


def _vector(value: Any, size: int, field: str) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidError(f"{size} numbers", field) from exc
    if v.shape != (size,) or not np.all(np.isfinite(v)):
        raise InvalidError(f"{size} finite numbers", field)
    return v


class _InForce:
    """What the station measures with now: each sensor's calibration in force and the
    robot model in force (none: the nominal robot)."""

    def __init__(self, session: Session, station_id: int) -> None:
        self.sensors: dict[str, Sensor] = {s.name: s for s in sensors_of(session, station_id)}
        self.calibration_ids: dict[str, int] = {}
        self.T: dict[str, np.ndarray] = {}
        for name, sensor in self.sensors.items():
            found = calibrations.active_calibration_id(session, sensor.id)
            if found is None:
                raise ConflictError(f"sensor {name!r} has no active calibration", "station")
            self.calibration_ids[name] = found
            self.T[name] = np.asarray(calibrations.get_calibration(session, found).T, dtype=float)
        row, self.robot = robot_models.robot_model_in_force(session, station_id)
        self.robot_model_id = None if row is None else row.id


def _base_points(
    config: StationConfig, in_force: _InForce, load: Mapping[str, Any], field: str
) -> np.ndarray:
    """One load's points (n, 3), base frame, as a product's are placed (Eq. 1-2 through
    the calibrations and robot model in force), in the station's point order."""
    readings = load.get("readings")
    if not isinstance(readings, list):
        raise InvalidError("a load is {'readings': [...]} as a product's", f"{field}.readings")
    names = [p.name for p in config.points]
    index = {n: k for k, n in enumerate(names)}
    order: list[int] = [-1] * len(names)
    for i, r in enumerate(readings):
        k = index.get(str(r.get("point"))) if isinstance(r, Mapping) else None
        if k is None:
            raise InvalidError("unknown point", f"{field}.readings[{i}].point")
        if order[k] >= 0:
            raise InvalidError(f"point {names[k]} is given twice", f"{field}.readings[{i}].point")
        order[k] = i
    missing = [names[k] for k, i in enumerate(order) if i < 0]
    if missing:
        raise InvalidError(f"readings missing for points {', '.join(missing)}", f"{field}.readings")
    p = np.empty((len(names), 3))
    flexible: list[int] = []
    flanges: list[np.ndarray] = []
    joints: list[list[float] | None] = []
    for k, point in enumerate(config.points):
        i = order[k]
        r = readings[i]
        where = f"{field}.readings[{i}]"
        p[k] = _vector(r.get("p_sensor_mm"), 3, f"{where}.p_sensor_mm")
        kind = in_force.sensors[point.sensor].kind
        if kind == "flexible":
            if r.get("T_base_flange") is None:
                raise InvalidError("a flexible-sensor reading needs the flange pose",
                                   f"{where}.T_base_flange")  # fmt: skip
            try:
                flanges.append(parse_pose(r["T_base_flange"], f"{where}.T_base_flange"))
            except InputError as exc:
                raise InvalidError(exc.message, exc.field) from exc
            q = r.get("joints_deg")
            joints.append(None if q is None else _vector(q, 6, f"{where}.joints_deg").tolist())
            flexible.append(k)
        elif r.get("T_base_flange") is not None:
            raise InvalidError("a stationary-sensor reading has no flange pose",
                               f"{where}.T_base_flange")  # fmt: skip
    T_sensor = np.stack([in_force.T[point.sensor] for point in config.points])
    try:
        judged = judge_product(
            p,
            T_sensor,
            flexible,
            np.stack(flanges) if flanges else np.empty((0, 4, 4)),
            np.array([pt.nominal_work_mm for pt in config.points], dtype=float),
            np.repeat(np.array([[pt.tolerance_mm] for pt in config.points], dtype=float), 3, 1),
            {role: names.index(config.rps_point(role).name) for role in "ABC"},
            None,
            None if in_force.robot is None else [in_force.robot] * len(flexible),
            joints,
        )
    except ReadingError as exc:
        raise InvalidError(exc.message, f"{field}.readings") from exc
    except InputError as exc:
        raise InvalidError(exc.message, exc.field) from exc
    return np.asarray(judged.base_mm, dtype=float)


def _loads(
    config: StationConfig, in_force: _InForce, loads: Sequence[Mapping[str, Any]]
) -> np.ndarray:
    if not 1 <= len(loads) <= MAX_LOADS:
        raise InvalidError(f"give 1 to {MAX_LOADS} loads of the master", "loads")
    return np.stack(
        [_base_points(config, in_force, load, f"loads[{i}]") for i, load in enumerate(loads)]
    )


def _flexible_mask(config: StationConfig) -> np.ndarray:
    flexible = config.flexible_sensor.name
    return np.array([p.sensor == flexible for p in config.points], dtype=bool)


def record_reference(
    session: Session,
    station_id: int,
    loads: Sequence[Mapping[str, Any]],
    who: str,
    why: str,
    serial: str | None = None,
) -> MasterReference:
    """Record the master's reference from ``loads`` (each ``{"readings": [...]}`` as a
    product's readings): the mean of the loads' base-frame points, each brought onto the
    first load's seating; it becomes the one later checks compare against.

    Raises
    ------
    ConflictError
        A sensor without an active calibration (``station``).
    InvalidError
        A bad load or reading (``loads[l].readings[i]...``), no reason (``why``), flexible
        points that do not fix the seating (``flexible``).
    """
    station = _station(session, station_id)
    config = station_from_dict(station.config)
    if not why.strip():
        raise InvalidError("say why the master's reference is recorded", "why")
    in_force = _InForce(session, station_id)
    measured = _loads(config, in_force, loads)
    try:
        reference = reference_from_loads(measured, _flexible_mask(config))
    except InputError as exc:
        raise InvalidError(exc.message, exc.field) from exc
    row = MasterReference(
        station_id=station_id,
        serial=serial or config.master_check.serial,
        loads=len(loads),
        points={p.name: [float(v) for v in reference[k]] for k, p in enumerate(config.points)},
        calibration_ids=dict(sorted(in_force.calibration_ids.items())),
        robot_model_id=in_force.robot_model_id,
        why=why,
        created_by=who,
    )
    session.add(row)
    session.flush()
    return row


def reference_in_force(session: Session, station_id: int) -> MasterReference | None:
    """The station's latest master reference (none recorded: ``None``)."""
    return session.scalar(
        select(MasterReference)
        .where(MasterReference.station_id == station_id)
        .order_by(MasterReference.id.desc())
        .limit(1)
    )


def run_master_check(
    session: Session,
    station_id: int,
    loads: Sequence[Mapping[str, Any]],
    who: str,
    *,
    limit_mm: float | None = None,
    auto_apply: bool | None = None,
) -> MasterCheckRow:
    """Check the stationary sensors against the master's reference from ``loads`` and
    store the check. ``limit_mm`` and ``auto_apply`` default to the station's
    ``master_check`` settings; with ``auto_apply`` a check that is out puts the plausible
    part of its update in force (:func:`apply_master_update`, why: the automatic rule); a
    sensor whose motion is beyond the bounds is never corrected and raises the alarm.

    Raises
    ------
    ConflictError
        No reference recorded, or a sensor without an active calibration (``station``).
    InvalidError
        A bad load (``loads...``), a bad limit (``limit_mm``).
    """
    station = _station(session, station_id)
    config = station_from_dict(station.config)
    settings = config.master_check
    reference = reference_in_force(session, station_id)
    if reference is None:
        raise ConflictError(
            "no master reference: record one (POST .../master-checks/reference) right after "
            "commissioning",
            "station",
        )
    in_force = _InForce(session, station_id)
    measured = _loads(config, in_force, loads)
    names = [p.name for p in config.points]
    missing = [n for n in names if n not in reference.points]
    if missing:
        raise ConflictError(f"the reference has no point {missing[0]}: record a new one", "station")
    limit = settings.limit_mm if limit_mm is None else float(limit_mm)
    try:
        check = solve_master_check(
            np.array([reference.points[n] for n in names], dtype=float),
            measured,
            names,
            [p.sensor for p in config.points],
            _flexible_mask(config),
            limit,
            shift_bound_mm=settings.shift_bound_mm,
            rotation_bound_deg=settings.rotation_bound_deg,
            fit_limit_mm=settings.fit_limit_mm,
        )
    except InputError as exc:
        raise InvalidError(exc.message, exc.field) from exc
    proposed = {
        s.sensor: as_nested_list(s.T_correction @ in_force.T[s.sensor])
        for s in check.sensors
        if s.verdict == "out" and s.plausible
    }
    row = MasterCheckRow(
        station_id=station_id,
        reference_id=reference.id,
        loads=len(loads),
        calibration_ids=dict(sorted(in_force.calibration_ids.items())),
        limit_mm=limit,
        verdict=check.verdict,
        shift_max_mm=max((s.shift_mm for s in check.sensors), default=0.0),
        flexible_residual_rms_mm=check.flexible_residual_rms_mm,
        plausible=check.plausible,
        alarm=check.reason,
        result=check.as_json(),
        proposed=proposed,
        created_by=who,
    )
    session.add(row)
    session.flush()
    if check.reason:
        log.warning("master check %d of station %s: alarm: %s", row.id, station.name, check.reason)
    apply = settings.auto_apply if auto_apply is None else auto_apply
    if apply and proposed:
        apply_master_update(
            session,
            row.id,
            who,
            f"master check {row.id}: {', '.join(sorted(proposed))} moved over the "
            f"{limit:g} mm limit (automatic: the station's master_check.auto_apply)",
        )
    return row


def get_master_check(session: Session, check_id: int) -> MasterCheckRow:
    return get_row(session, MasterCheckRow, check_id, "master check", "master_check")


def apply_master_update(session: Session, check_id: int, who: str, why: str) -> MasterCheckRow:
    """Put a master check's update in force (audited): per sensor it proposes, a stationary
    calibration whose ``T`` is the proposed ``T_base_sensor`` (``inputs``: the check, the
    reference, the parent calibration), activated with ``who`` and ``why``.

    Raises
    ------
    ConflictError
        Already applied, nothing proposed (``master_check``: the alarm when a sensor is
        beyond the bounds), or a sensor's calibration in force is no longer the one checked.
    InvalidError
        No reason given (``why``).
    """
    row = get_master_check(session, check_id)
    if not why.strip():
        raise InvalidError("say why the master check's update is put in force", "why")
    if row.applied_calibration_ids is not None:
        raise ConflictError(f"master check {row.id} was applied already", "master_check")
    if not row.proposed:
        reason = row.alarm or "no sensor is out of the limit"
        raise ConflictError(f"master check {row.id} proposes no update: {reason}", "master_check")
    sensors = {s.name: s for s in sensors_of(session, row.station_id)}
    shifts = {s["sensor"]: s for s in row.result["sensors"]}
    for name in row.proposed:
        now = calibrations.active_calibration_id(session, sensors[name].id)
        if now != row.calibration_ids[name]:
            raise ConflictError(
                f"master check {row.id} measured {name} with calibration "
                f"{row.calibration_ids[name]}; calibration {now} is in force now: run a new "
                "check",
                "master_check",
            )
    applied = {}
    for name, T in sorted(row.proposed.items()):
        shift = shifts[name]
        made = calibrations.record_calibration(
            session,
            sensors[name],
            T,
            inputs={
                "master_check_id": row.id,
                "master_reference_id": row.reference_id,
                "parent_calibration_id": row.calibration_ids[name],
            },
            result={
                "T_base_sensor": T,
                "master_check_id": row.id,
                "translation_mm": shift["translation_mm"],
                "rotation_deg": shift["rotation_deg"],
                "fixed": shift["fixed"],
                "dropped": shift["dropped"],
            },
            residuals={"shift_mm": shift["shift_mm"], "load_scatter_mm": shift["load_scatter_mm"]},
            residual_rms=shift["residual_rms_mm"],
            warnings=[],
            who=who,
            kind="stationary",
        )
        calibrations.activate(session, made.id, who, why)
        applied[name] = made.id
    row.applied_calibration_ids = applied
    row.applied_by = who
    row.applied_at = utcnow()
    session.flush()
    return row


def master_checks_of(session: Session, station_id: int, limit: int = 200) -> list[MasterCheckRow]:
    """The station's last ``limit`` checks, oldest first (the trend)."""
    rows = session.scalars(
        select(MasterCheckRow)
        .where(MasterCheckRow.station_id == station_id)
        .order_by(MasterCheckRow.id.desc())
        .limit(limit)
    )
    return list(reversed(list(rows)))


def public_reference(row: MasterReference) -> dict[str, Any]:
    return {
        "id": row.id,
        "station_id": row.station_id,
        "serial": row.serial,
        "loads": row.loads,
        "points": row.points,
        "calibration_ids": row.calibration_ids,
        "robot_model_id": row.robot_model_id,
        "why": row.why,
        "created_by": row.created_by,
        "created_at": row.created_at,
    }


def public(row: MasterCheckRow, *, full: bool = True) -> dict[str, Any]:
    """A check as the API answers it (``full``: with the engine's whole answer)."""
    out: dict[str, Any] = {
        "id": row.id,
        "station_id": row.station_id,
        "reference_id": row.reference_id,
        "loads": row.loads,
        "calibration_ids": row.calibration_ids,
        "verdict": row.verdict,
        "limit_mm": row.limit_mm,
        "shift_max_mm": row.shift_max_mm,
        "flexible_residual_rms_mm": row.flexible_residual_rms_mm,
        "plausible": row.plausible,
        "alarm": row.alarm,
        "sensors": [
            {
                k: s[k]
                for k in (
                    "sensor",
                    "translation_mm",
                    "rotation_deg",
                    "shift_mm",
                    "fixed",
                    "dropped",
                    "verdict",
                    "plausible",
                    "reason",
                )
            }
            for s in row.result.get("sensors", [])
        ],
        "proposed": row.proposed,
        "applied": row.applied_calibration_ids is not None,
        "applied_calibration_ids": row.applied_calibration_ids,
        "applied_by": row.applied_by,
        "applied_at": row.applied_at,
        "created_by": row.created_by,
        "created_at": row.created_at,
    }
    if full:
        out["result"] = row.result
    return out


__all__ = [
    "apply_master_update",
    "config_of",
    "get_master_check",
    "master_checks_of",
    "public",
    "public_reference",
    "record_reference",
    "reference_in_force",
    "run_master_check",
]
