"""Drift checks through the store: plan, check, the audited update, the automatic rule and
its bounds, and every bad input on its field.

The station is the paper cell; in force are a robot calibration of a known chain
(tests/utils/drift.py) and its robot model. Scans are noise-free scans of that model
warmed (known joint zeros, growth and sensor offset) at the service's own plan.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.engine.frames import invert
from backend.engine.robot_calibration import RobotCalibration, RobotScan
from backend.services import calibrations
from backend.services import drift_checks as dc
from backend.services import robot_models as rm
from backend.services.errors import ConflictError, InvalidError, NotFoundError
from backend.services.stations import get_sensor, get_station, import_station, spec_from_config
from backend.sim.render import laser_stripe_on_sphere
from db.models import ActivationEvent, Calibration, DriftCheckRow, RobotModel
from db.session import make_engine, make_sessionmaker
from tests.utils.drift import (
    GROWTH,
    IN_FORCE,
    OFFSET,
    STATION,
    ZEROS,
    commission_robot,
    scans_at,
    warmed,
)


@pytest.fixture
def session(migrated_url: str) -> Iterator[Session]:
    engine = make_engine(migrated_url)
    with make_sessionmaker(engine)() as s:
        import_station(s, spec_from_config(STATION))
        yield s
    engine.dispose()


def _station_id(session: Session) -> int:
    return get_station(session, STATION.name).id


def _commission(session: Session, robot: RobotCalibration = IN_FORCE) -> int:
    """A robot calibration and its robot model in force, as a robot session leaves them."""
    model_id = commission_robot(session, STATION.name, robot)
    assert rm.robot_model_id_in_force(session, _station_id(session)) == model_id
    return model_id


def _body(scans: list[RobotScan]) -> list[dict[str, Any]]:
    return [
        {
            "sphere": s.sphere,
            "joints_deg": list(s.joints_deg),
            "centre_mm": list(s.centre_sensor_mm),
        }
        for s in scans
    ]


def _warm_scans(
    session: Session, truth: RobotCalibration | None = None, **warmth: Any
) -> list[dict[str, Any]]:
    plan = dc.plan(session, _station_id(session))
    truth = truth or warmed(IN_FORCE, **warmth)
    return _body(scans_at(truth, np.asarray(plan["joints_deg"]), plan["spheres"]))


def test_plan_is_of_the_model_in_force_and_determines_the_subset(session: Session) -> None:
    model_id = _commission(session)
    plan = dc.plan(session, _station_id(session))
    assert plan["robot_model_id"] == model_id
    assert len(plan["joints_deg"]) == STATION.drift_check.n_scans == 10
    assert plan["dropped"] == [] and len(plan["identifiable"]) == 10
    assert plan["limit_mm"] == pytest.approx(0.05)
    assert dc.plan(session, _station_id(session))["joints_deg"] == plan["joints_deg"]
    assert len(dc.plan(session, _station_id(session), n_scans=8)["joints_deg"]) == 8


def test_a_check_is_stored_with_its_residuals_and_proposed_update(session: Session) -> None:
    model_id = _commission(session)
    row = dc.run_drift_check(session, _station_id(session), _warm_scans(session), "plc")
    assert row.robot_model_id == model_id and row.created_by == "plc"
    assert row.verdict == "out" and row.plausible and row.alarm == ""
    assert row.applied_robot_model_id is None  # the station does not apply by itself
    assert row.residual_rms_mm > 0.05 and row.residual_rms_after_mm < 1e-6
    for j in range(6):
        assert row.result["estimate"][f"A{j + 1}.zero"] == pytest.approx(ZEROS[j], abs=1e-7)
    assert row.result["estimate"]["growth"] == pytest.approx(GROWTH * 1e6, abs=1e-4)
    np.testing.assert_allclose(row.result["sensor_offset_mm"], OFFSET, atol=1e-7)
    proposed = RobotCalibration.from_json(row.proposed)
    np.testing.assert_allclose(
        proposed.chain.zero_offsets_deg, IN_FORCE.chain.zero_offsets_deg + ZEROS, atol=1e-7
    )
    assert len(row.scans) == 10 and set(row.scans[0]) == {
        "sphere",
        "joints_deg",
        "centre_sensor_mm",
    }
    public = dc.public(row)
    assert public["verdict"] == "out" and public["applied"] is False
    assert [r.id for r in dc.drift_checks_of(session, _station_id(session))] == [row.id]


def test_applying_puts_the_update_in_force_on_both_layers_audited(session: Session) -> None:
    model_id = _commission(session)
    station_id = _station_id(session)
    truth = warmed(IN_FORCE)
    row = dc.run_drift_check(session, station_id, _warm_scans(session, truth), "plc")
    dc.apply_drift_update(session, row.id, "tech", "the arm warmed")
    drift = session.get(RobotModel, row.applied_robot_model_id)
    assert drift is not None
    assert (drift.source, drift.parent_id, drift.drift_check_id) == ("drift", model_id, row.id)
    assert "growth +150.0 ppm" in drift.note
    assert rm.robot_model_id_in_force(session, station_id) == drift.id
    hand_eye = session.get(Calibration, row.applied_calibration_id)
    assert hand_eye is not None and hand_eye.kind == "flexible"
    assert hand_eye.inputs["robot_model_id"] == drift.id  # solved through the drift model
    np.testing.assert_allclose(hand_eye.T, truth.T_flange_sensor, atol=1e-9)
    flexible = get_sensor(session, station_id, STATION.flexible_sensor.name)
    assert calibrations.active_calibration_id(session, flexible.id) == hand_eye.id
    assert rm.gauge_warnings(session, station_id) == []
    events = session.scalars(
        select(ActivationEvent).where(ActivationEvent.who == "tech").order_by(ActivationEvent.id)
    ).all()
    assert [(e.subject, e.activated_id, e.why) for e in events] == [
        ("robot", drift.id, "the arm warmed"),
        ("calibration", hand_eye.id, "the arm warmed"),
    ]
    assert row.applied_by == "tech" and row.applied_at is not None
    with pytest.raises(ConflictError) as err:
        dc.apply_drift_update(session, row.id, "tech", "again")
    assert err.value.field == "drift_check" and "applied already" in err.value.message
    # The same warm arm checked again through the updated model: nothing left.
    again = dc.run_drift_check(session, station_id, _warm_scans(session, truth), "plc")
    assert again.robot_model_id == drift.id and again.verdict == "ok"
    assert again.residual_max_mm < 1e-6


def test_the_station_applies_a_plausible_update_by_itself_when_configured(
    session: Session,
) -> None:
    _commission(session)
    station = get_station(session, STATION.name)
    station.config = {**station.config, "drift_check": {"auto_apply": True, "limit_mm": 0.08}}
    session.flush()
    assert dc.config_of(station).auto_apply
    small = dc.run_drift_check(
        session,
        station.id,
        _warm_scans(session, zeros=ZEROS / 10, growth=GROWTH / 10, offset=OFFSET / 10),
        "plc",
    )
    assert small.verdict == "ok" and small.limit_mm == pytest.approx(0.08)
    assert small.applied_robot_model_id is None  # within its limit: nothing to correct
    row = dc.run_drift_check(session, station.id, _warm_scans(session), "plc")
    assert row.verdict == "out" and row.applied_robot_model_id is not None
    event = session.scalars(
        select(ActivationEvent)
        .where(ActivationEvent.subject == "robot")
        .order_by(ActivationEvent.id.desc())
    ).first()
    assert event is not None and event.who == "plc"
    assert event.why.startswith(f"drift check {row.id}: ")
    assert "automatic: the station's drift_check.auto_apply" in event.why
    # A call may override the station's rule.
    _commission(session)
    kept = dc.run_drift_check(session, station.id, _warm_scans(session), "plc", auto_apply=False)
    assert kept.verdict == "out" and kept.applied_robot_model_id is None


def test_an_implausible_update_raises_an_alarm_and_is_never_applied(session: Session) -> None:
    model_id = _commission(session)
    station_id = _station_id(session)
    crash = _warm_scans(session, zeros=np.array([0.0, 0.15, 0.0, 0.0, 0.0, 0.0]))
    row = dc.run_drift_check(session, station_id, crash, "plc", auto_apply=True)
    assert row.verdict == "out" and not row.plausible
    assert "A2 zero would move +0.1500 deg (bound 0.1 deg)" in row.alarm
    assert row.applied_robot_model_id is None
    assert rm.robot_model_id_in_force(session, station_id) == model_id
    with pytest.raises(ConflictError) as err:
        dc.apply_drift_update(session, row.id, "tech", "try")
    assert err.value.field == "drift_check" and "not plausible" in err.value.message
    kinds = [w["kind"] for w in dc.drift_check_warnings(session, station_id)]
    assert kinds == ["drift_check", "drift_alarm"]
    _commission(session)  # the robot recalibrated: the old model's warnings go
    assert dc.drift_check_warnings(session, station_id) == []


def test_the_cumulative_drift_since_the_identified_model_is_bounded(session: Session) -> None:
    _commission(session)
    station_id = _station_id(session)
    step = np.array([0.0, 0.0, 0.06, 0.0, 0.0, 0.0])
    first = dc.run_drift_check(
        session, station_id, _warm_scans(session, zeros=step, growth=0.0, offset=np.zeros(3)), "p"
    )
    dc.apply_drift_update(session, first.id, "tech", "warm")
    truth = warmed(IN_FORCE, 2 * step, 0.0, np.zeros(3))
    second = dc.run_drift_check(session, station_id, _warm_scans(session, truth), "p")
    assert second.result["estimate"]["A3.zero"] == pytest.approx(0.06, abs=1e-7)
    assert not second.plausible
    assert "A3 zero would be +0.1200 deg from the identified model's" in second.alarm


def test_a_stripe_is_fitted_as_a_robot_scan_is(session: Session) -> None:
    _commission(session)
    body = _warm_scans(session)
    flex = STATION.flexible_sensor
    truth = warmed(IN_FORCE)
    q = np.asarray(body[0]["joints_deg"])
    sphere = next(s for s in STATION.spheres if s.name == body[0]["sphere"])
    T_sensor_base = invert(truth.flange_poses_from_joints(q[None])[0] @ truth.T_flange_sensor)
    centre = (T_sensor_base @ np.append(sphere.centre_base_mm, 1.0))[:3]
    stripe = laser_stripe_on_sphere(
        centre, sphere.radius_mm, flex.laser_plane.as_tuple(), flex.K_array(),
        flex.image_size_wh, 400, 0.0, 0.0, 1,
    )  # fmt: skip
    body[0] = {
        "sphere": sphere.name,
        "joints_deg": list(q),
        "profile_mm": [None if np.isnan(p[0]) else list(p) for p in stripe],
    }
    row = dc.run_drift_check(session, _station_id(session), body, "plc")
    np.testing.assert_allclose(row.scans[0]["centre_sensor_mm"], centre, atol=1e-6)
    assert row.scans[0]["fit"]["n_points"] > 50
    assert row.residual_rms_after_mm < 1e-5


def _change(k: int, **values: Any) -> Any:
    def apply(body: list[dict[str, Any]]) -> list[dict[str, Any]]:
        body[k] = {**body[k], **values}
        return body

    return apply


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda b: [], "scans"),
        (lambda b: b * 4, "scans"),
        (lambda b: b[:4], "scans"),
        (lambda b: [s for s in b if s["sphere"] == "sphere1"] * 2, "scans"),
        (_change(0, sphere="sphere9"), "scans[0].sphere"),
        (_change(1, joints_deg=[0.0, -200.0, 90.0, 0.0, 30.0, 0.0]), "scans[1].joints_deg[1]"),
        (_change(2, joints_deg=[0.0, 1.0]), "scans[2].joints_deg"),
        (_change(3, joints_deg="up"), "scans[3].joints_deg"),
        (_change(2, profile_mm=[[0.0, 0.0, 300.0]]), "scans[2]"),
        (_change(0, centre_mm=[1.0, float("nan"), 2.0]), "scans[0].centre_mm"),
        (_change(4, centre_mm=None, profile_mm=[[0.0, 1.0, 2.0]] * 3), "scans[4].profile_mm"),
    ],
)
def test_bad_scans_name_their_field(session: Session, change: Any, field: str) -> None:
    _commission(session)
    with pytest.raises(InvalidError) as err:
        dc.run_drift_check(session, _station_id(session), change(_warm_scans(session)), "plc")
    assert err.value.field == field
    assert session.scalars(select(DriftCheckRow)).all() == []


def test_bad_requests_name_their_field(session: Session) -> None:
    station_id = _station_id(session)
    with pytest.raises(ConflictError) as err:
        dc.plan(session, station_id)
    assert err.value.field == "station" and "no robot model in force" in err.value.message
    _commission(session)
    body = _warm_scans(session)
    with pytest.raises(InvalidError) as invalid:
        dc.run_drift_check(session, station_id, body, "plc", limit_mm=0.0)
    assert invalid.value.field == "limit_mm"
    with pytest.raises(NotFoundError) as missing:
        dc.apply_drift_update(session, 999, "tech", "why")
    assert missing.value.field == "drift_check"
    with pytest.raises(NotFoundError) as missing:
        dc.plan(session, 999)
    assert missing.value.field == "station"
    row = dc.run_drift_check(session, station_id, body, "plc")
    with pytest.raises(InvalidError) as invalid:
        dc.apply_drift_update(session, row.id, "tech", " ")
    assert invalid.value.field == "why"
    _commission(session)  # another robot model put in force since the check
    with pytest.raises(ConflictError) as err:
        dc.apply_drift_update(session, row.id, "tech", "late")
    assert err.value.field == "drift_check" and "run a new check" in err.value.message
