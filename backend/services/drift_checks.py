"""Drift checks: the standard spheres watch the robot model in force (beyond the paper).

A drift check (``docs/robot_calibration.md``, Drift check; the engine's
:mod:`backend.engine.drift_check`) scans both spheres from a short fixed plan
(:func:`plan`), measures their centres through the robot model in force and the hand-eye in
force, and proposes an update: joint zeros, the links' thermal growth and the flexible
sensor's reading offset. Each check is stored (:class:`~db.models.DriftCheckRow`) with its
scans, residuals, verdict against the station's limit and the proposed model.

Putting an update in force (:func:`apply_drift_update`) is audited like any calibration:
a robot model of source ``"drift"`` (parent: the model checked) is recorded and activated
on the robot layer (:mod:`backend.services.robot_models`), and the hand-eye moved by the
sensor's offset is recorded as a flexible calibration solved through that model and
activated, both with the same who and why. A station configured so
(``drift_check.auto_apply`` in its YAML, :class:`~backend.station.config.DriftCheckConfig`)
applies a plausible update of a check that is out by itself. An update beyond the bounds
(a crash, a slipped gear, a moved sphere, a knocked sensor: not warmth) is never applied;
the check raises an alarm instead (``alarm``: its reason), which the dashboard shows.

Every function takes a session and ids, no HTTP: the REST routes, ``hvi run``'s line and
``hvi sim month`` call the same ones.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.engine.drift_check import plan_drift_check, solve_drift_check
from backend.engine.errors import InputError
from backend.engine.frames import as_nested_list
from backend.engine.robot_calibration import RobotCalibration, RobotScan
from backend.engine.sphere_fit import sphere_centre_from_profile
from backend.services import calibrations, robot_models
from backend.services.errors import ConflictError, InvalidError
from backend.services.robot_scans import check_joint_limits, scanned_sphere
from backend.services.rows import get_row
from backend.services.stations import sensors_of
from backend.station.config import DriftCheckConfig, StationConfig, station_from_dict
from db.models import Calibration, DriftCheckRow, RobotModel, Sensor, Station, utcnow

log = logging.getLogger(__name__)

#: Most scans one check takes.
MAX_SCANS = 30


def config_of(station: Station) -> DriftCheckConfig:
    """The station's drift check settings (its YAML's ``drift_check``, else the defaults)."""
    return _station_config(station).drift_check


def _station_config(station: Station) -> StationConfig:
    return station_from_dict(station.config)


def _station(session: Session, station_id: int) -> Station:
    return get_row(session, Station, station_id, "station", "station")


def _flexible(session: Session, station_id: int) -> Sensor:
    for sensor in sensors_of(session, station_id):
        if sensor.kind == "flexible":
            return sensor
    raise ConflictError("the station has no flexible sensor to scan the spheres", "station")


def _in_force(
    session: Session, station_id: int
) -> tuple[RobotModel, RobotCalibration, Calibration]:
    """The robot model in force, its calibration with the hand-eye in force, and that
    hand-eye's calibration; a conflict when either layer has nothing in force."""
    row, robot = robot_models.robot_model_in_force(session, station_id)
    if row is None or robot is None:
        raise ConflictError(
            "no robot model in force: a drift check measures against a robot calibration's "
            "model and its spheres; calibrate the robot first",
            "station",
        )
    flexible = _flexible(session, station_id)
    hand_eye_id = calibrations.active_calibration_id(session, flexible.id)
    if hand_eye_id is None:
        raise ConflictError("no hand-eye in force for the flexible sensor", "station")
    hand_eye = calibrations.get_calibration(session, hand_eye_id)
    checked = replace(robot, T_flange_sensor=np.asarray(hand_eye.T, dtype=float))
    return row, checked, hand_eye


def _identified_ancestor(session: Session, row: RobotModel) -> RobotCalibration:
    """The identified robot model ``row`` descends from by drift updates (itself if it is)."""
    while row.source != "identified" and row.parent_id is not None:
        row = robot_models.get_robot_model(session, row.parent_id)
    return robot_models.robot_of(row)


def plan(
    session: Session, station_id: int, n_scans: int | None = None, seed: int = 0
) -> dict[str, Any]:
    """The drift check's fixed scans for the robot model in force: the engine's
    :func:`~backend.engine.drift_check.plan_drift_check` over the station's spheres from
    the robot's home, with its conditioning; the same for the same model and seed."""
    station = _station(session, station_id)
    config = _station_config(station)
    row, robot, hand_eye = _in_force(session, station_id)
    flexible = config.flexible_sensor
    drift = plan_drift_check(
        robot,
        {s.name: s.radius_mm for s in config.spheres},
        flexible.laser_plane.as_tuple(),
        flexible.standoff_mm,
        config.drift_check.n_scans if n_scans is None else n_scans,
        seed,
        start_deg=np.asarray(config.robot.home_deg, dtype=float),
    )
    return {
        "robot_model_id": row.id,
        "hand_eye_calibration_id": hand_eye.id,
        "seed": seed,
        "limit_mm": config.drift_check.limit_mm,
        **drift.as_json(),
    }


def _scan(config: StationConfig, body: Mapping[str, Any], k: int) -> tuple[RobotScan, dict]:
    """One scan of the request as the engine takes it, and as it is stored (a stripe is
    fitted here, as a robot session's scans are)."""
    name = body.get("sphere")
    sphere = scanned_sphere(config, name, f"scans[{k}].sphere")
    try:
        joints = np.asarray(body.get("joints_deg"), dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidError("joints_deg is 6 numbers of degrees", f"scans[{k}].joints_deg") from exc
    if joints.shape != (6,) or not np.all(np.isfinite(joints)):
        raise InvalidError("joints_deg is 6 finite numbers of degrees", f"scans[{k}].joints_deg")
    check_joint_limits(config, joints, f"scans[{k}].joints_deg")
    stored: dict[str, Any] = {"sphere": name, "joints_deg": [float(v) for v in joints]}
    centre = body.get("centre_mm")
    profile = body.get("profile_mm")
    if (centre is None) == (profile is None):
        raise InvalidError("give exactly one of centre_mm and profile_mm", f"scans[{k}]")
    if profile is not None:
        try:
            points = np.array(
                [[np.nan] * 3 if p is None else p for p in profile], dtype=float
            ).reshape(-1, 3)
        except (TypeError, ValueError) as exc:
            raise InvalidError(
                "profile_mm is a list of [x, y, z] or null", f"scans[{k}].profile_mm"
            ) from exc
        try:
            fit = sphere_centre_from_profile(
                points,
                sphere.radius_mm,
                laser_plane=config.flexible_sensor.laser_plane.as_tuple(),
                field=f"scans[{k}].profile_mm",
            )
        except InputError as exc:
            raise InvalidError(exc.message, exc.field) from exc
        c = np.asarray(fit.centre_mm, dtype=float)
        stored["fit"] = {"fit_rms_mm": float(fit.fit_rms_mm), "n_points": int(fit.n_points_used)}
    else:
        try:
            c = np.asarray(centre, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidError("centre_mm is 3 numbers", f"scans[{k}].centre_mm") from exc
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise InvalidError("centre_mm is 3 finite numbers", f"scans[{k}].centre_mm")
    stored["centre_sensor_mm"] = [float(v) for v in c]
    return RobotScan(str(name), joints, c), stored


def run_drift_check(
    session: Session,
    station_id: int,
    scans: Sequence[Mapping[str, Any]],
    who: str,
    *,
    limit_mm: float | None = None,
    auto_apply: bool | None = None,
) -> DriftCheckRow:
    """Check the robot model in force against the spheres from ``scans`` and store it.

    Each scan is ``{"sphere", "joints_deg", "centre_mm" | "profile_mm"}`` (the sphere
    centre in the flexible sensor's frame, or the stripe it is fitted to), as a robot
    session's scans. ``limit_mm`` and ``auto_apply`` default to the station's
    ``drift_check`` settings. With ``auto_apply``, a check that is out and whose update is
    plausible is put in force (:func:`apply_drift_update`, why: the automatic rule); an
    implausible update is never applied and raises the check's alarm.

    Raises
    ------
    ConflictError
        No robot model or hand-eye in force (``station``).
    InvalidError
        A bad scan (``scans[i]...``), too few or of one sphere (``scans``), a bad limit.
    """
    station = _station(session, station_id)
    config = _station_config(station)
    settings = config.drift_check
    if not 1 <= len(scans) <= MAX_SCANS:
        raise InvalidError(f"a drift check takes 1 to {MAX_SCANS} scans", "scans")
    parsed = [_scan(config, body, k) for k, body in enumerate(scans)]
    row, robot, hand_eye = _in_force(session, station_id)
    limit = settings.limit_mm if limit_mm is None else limit_mm
    try:
        check = solve_drift_check(
            robot,
            [scan for scan, _ in parsed],
            limit,
            zero_bound_deg=settings.zero_bound_deg,
            growth_bound_ppm=settings.growth_bound_ppm,
            offset_bound_mm=settings.offset_bound_mm,
            reference=_identified_ancestor(session, row),
        )
    except InputError as exc:
        raise InvalidError(exc.message, exc.field) from exc
    stored = DriftCheckRow(
        station_id=station_id,
        robot_model_id=row.id,
        hand_eye_calibration_id=hand_eye.id,
        scans=[document for _, document in parsed],
        limit_mm=float(check.limit_mm),
        verdict=check.verdict,
        residual_rms_mm=float(check.residual_rms_mm),
        residual_max_mm=float(check.residual_max_mm),
        residual_rms_after_mm=float(check.residual_rms_after_mm),
        plausible=bool(check.plausible),
        alarm=check.reason,
        result=check.as_json(),
        proposed=check.updated.as_json(),
        created_by=who,
    )
    session.add(stored)
    session.flush()
    if not check.plausible:
        log.warning(
            "drift check %d of station %s: alarm: %s", stored.id, station.name, check.reason
        )
    apply = settings.auto_apply if auto_apply is None else auto_apply
    if apply and check.verdict == "out" and check.plausible:
        apply_drift_update(
            session,
            stored.id,
            who,
            f"drift check {stored.id}: {check.residual_rms_mm:.3f} mm RMS over the "
            f"{check.limit_mm:g} mm limit (automatic: the station's drift_check.auto_apply)",
        )
    return stored


def get_drift_check(session: Session, check_id: int) -> DriftCheckRow:
    return get_row(session, DriftCheckRow, check_id, "drift check", "drift_check")


def apply_drift_update(session: Session, check_id: int, who: str, why: str) -> DriftCheckRow:
    """Put a drift check's update in force (audited).

    Records the proposed robot model (source ``"drift"``, parent the model checked,
    ``drift_check_id`` this check) and activates it on the robot layer; records the
    hand-eye moved by the sensor's reading offset as a flexible calibration solved through
    that model and activates it; both events carry ``who`` and ``why``.

    Raises
    ------
    ConflictError
        Already applied, not plausible (its alarm), or the robot model or hand-eye in
        force is no longer the one checked (``drift_check``).
    InvalidError
        No reason given (``why``).
    """
    row = get_drift_check(session, check_id)
    if not why.strip():
        raise InvalidError("say why the drift update is put in force", "why")
    if row.applied_robot_model_id is not None:
        raise ConflictError(
            f"drift check {row.id} was applied already (robot model {row.applied_robot_model_id})",
            "drift_check",
        )
    if not row.plausible:
        raise ConflictError(
            f"drift check {row.id}'s update is not plausible and is never applied: {row.alarm}",
            "drift_check",
        )
    model_id = robot_models.robot_model_id_in_force(session, row.station_id)
    flexible = _flexible(session, row.station_id)
    hand_eye_id = calibrations.active_calibration_id(session, flexible.id)
    if model_id != row.robot_model_id or hand_eye_id != row.hand_eye_calibration_id:
        raise ConflictError(
            f"drift check {row.id} measured robot model {row.robot_model_id} with hand-eye "
            f"{row.hand_eye_calibration_id}; robot model {model_id} and hand-eye "
            f"{hand_eye_id} are in force now: run a new check",
            "drift_check",
        )
    parent = robot_models.get_robot_model(session, row.robot_model_id)
    updated = RobotCalibration.from_json(row.proposed)
    estimate = row.result["estimate"]
    note = (
        f"drift check {row.id}: growth {estimate['growth']:+.1f} ppm, joint zeros "
        + ", ".join(f"{estimate[f'A{j}.zero']:+.4f}" for j in range(1, 7))
        + " deg"
    )
    model = robot_models.record_robot_model(
        session,
        row.station_id,
        updated,
        source="drift",
        who=who,
        calibration_id=parent.calibration_id,
        parent_id=parent.id,
        drift_check_id=row.id,
        note=note,
    )
    robot_models.activate_robot_model(session, model.id, who, why)
    offset = [float(v) for v in row.result["sensor_offset_mm"]]
    T = as_nested_list(updated.T_flange_sensor)
    hand_eye = calibrations.record_calibration(
        session,
        flexible,
        T,
        inputs={
            "drift_check_id": row.id,
            "robot_model_id": model.id,
            "parent_calibration_id": row.hand_eye_calibration_id,
        },
        result={"T_flange_sensor": T, "sensor_offset_mm": offset, "drift_check_id": row.id},
        residuals=row.result["residuals_after_mm"],
        residual_rms=row.residual_rms_after_mm,
        warnings=[],
        who=who,
        kind="flexible",
    )
    calibrations.activate(session, hand_eye.id, who, why)
    row.applied_robot_model_id = model.id
    row.applied_calibration_id = hand_eye.id
    row.applied_by = who
    row.applied_at = utcnow()
    session.flush()
    return row


def drift_checks_of(session: Session, station_id: int, limit: int = 200) -> list[DriftCheckRow]:
    """The station's last ``limit`` checks, oldest first (the trend)."""
    rows = session.scalars(
        select(DriftCheckRow)
        .where(DriftCheckRow.station_id == station_id)
        .order_by(DriftCheckRow.id.desc())
        .limit(limit)
    )
    return list(reversed(list(rows)))


def public(row: DriftCheckRow, *, full: bool = True) -> dict[str, Any]:
    """A check as the API answers it (``full``: with residuals, estimate and scans)."""
    out: dict[str, Any] = {
        "id": row.id,
        "station_id": row.station_id,
        "robot_model_id": row.robot_model_id,
        "hand_eye_calibration_id": row.hand_eye_calibration_id,
        "verdict": row.verdict,
        "limit_mm": row.limit_mm,
        "residual_rms_mm": row.residual_rms_mm,
        "residual_max_mm": row.residual_max_mm,
        "residual_rms_after_mm": row.residual_rms_after_mm,
        "plausible": row.plausible,
        "alarm": row.alarm,
        "applied": row.applied_robot_model_id is not None,
        "applied_robot_model_id": row.applied_robot_model_id,
        "applied_calibration_id": row.applied_calibration_id,
        "applied_by": row.applied_by,
        "applied_at": row.applied_at,
        "estimate": dict(row.result.get("estimate", {})),
        "sensor_offset_mm": list(row.result.get("sensor_offset_mm", [])),
        "created_by": row.created_by,
        "created_at": row.created_at,
    }
    if full:
        out["result"] = row.result
        out["scans"] = row.scans
    return out


def drift_check_warnings(session: Session, station_id: int) -> list[dict[str, Any]]:
    """What the dashboard warns of, about the robot model in force (a recalibration of the
    robot clears the warnings of the model before): its last check out of its limit and
    not applied, and every alarm of its checks (an implausible update)."""
    in_force = robot_models.robot_model_id_in_force(session, station_id)
    rows = [r for r in drift_checks_of(session, station_id, 50) if r.robot_model_id == in_force]
    warnings: list[dict[str, Any]] = []
    if rows and rows[-1].verdict == "out" and rows[-1].applied_robot_model_id is None:
        last = rows[-1]
        warnings.append(
            {
                "kind": "drift_check",
                "drift_check_id": last.id,
                "message": f"drift check {last.id}: {last.residual_rms_mm:.3f} mm RMS, out of "
                f"its {last.limit_mm:g} mm limit; its update is not in force",
            }
        )
    for row in rows:
        if row.alarm:
            warnings.append(
                {
                    "kind": "drift_alarm",
                    "drift_check_id": row.id,
                    "message": f"drift check {row.id}: {row.alarm}",
                }
            )
    return warnings


__all__ = [
    "apply_drift_update",
    "config_of",
    "drift_check_warnings",
    "drift_checks_of",
    "get_drift_check",
    "plan",
    "public",
    "run_drift_check",
]
