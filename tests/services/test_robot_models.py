"""The robot layer: robot models in force per station, audited activation, rollback on
this layer only, and back to the nominal robot only with its predicted loss confirmed.

The robot's known error is a shift of its whole chain along base x (the base frame is
off by ``SHIFT_MM``): at any joints the calibrated flange is exactly that far from the
nominal one, so the predicted loss of going back to nominal is exactly ``SHIFT_MM``.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.services import calibrations
from backend.services import robot_models as rm
from backend.services.errors import ConflictError, InvalidError, NotFoundError
from backend.services.stations import get_sensor, get_station, import_station, spec_from_config
from backend.station.config import load_station
from db.models import ActivationEvent
from db.session import make_engine, make_sessionmaker
from tests.utils.synthetic import shifted_robot

JOINTS = [[0.0, -60.0, 100.0, 0.0, 50.0, 0.0], [20.0, -70.0, 95.0, 10.0, 40.0, -30.0],
          [-15.0, -55.0, 110.0, -20.0, 60.0, 45.0]]  # fmt: skip
CENTRES = [[0.0, 5.0, 250.0], [3.0, -2.0, 240.0], [-4.0, 1.0, 260.0]]


@pytest.fixture
def session(migrated_url: str) -> Iterator[Session]:
    engine = make_engine(migrated_url)
    with make_sessionmaker(engine)() as s:
        import_station(s, spec_from_config(load_station()))
        yield s
    engine.dispose()


def _station_id(session: Session) -> int:
    return get_station(session, load_station().name).id


def _robot_calibration(session: Session, shift_x_mm: float) -> tuple[int, int]:
    """A robot calibration as a robot session's solve records it: (calibration, model)."""
    config = load_station()
    station_id = _station_id(session)
    robot = shifted_robot(shift_x_mm)
    made = calibrations.record_calibration(
        session, get_sensor(session, station_id, config.flexible_sensor.name),
        robot.T_flange_sensor.tolist(),
        inputs={"scans": [{"sphere": "sphere1", "joints_deg": q, "centre_sensor_mm": c}
                          for q, c in zip(JOINTS, CENTRES, strict=True)]},
        result={"robot": robot.as_json()}, residuals=[], residual_rms=None, warnings=[],
        who="t", kind="robot",
    )  # fmt: skip
    model = rm.record_robot_model(
        session, station_id, robot, source="identified", who="t", calibration_id=made.id
    )
    return made.id, model.id


def _events(session: Session) -> list[tuple[str, int | None, int | None, str]]:
    rows = session.scalars(
        select(ActivationEvent)
        .where(ActivationEvent.subject == "robot")
        .order_by(ActivationEvent.id)
    )
    return [(e.action, e.activated_id, e.previous_id, e.why) for e in rows]


def test_activation_is_audited_and_rollback_stacks_on_the_robot_layer(session: Session) -> None:
    station_id = _station_id(session)
    assert rm.robot_model_in_force(session, station_id) == (None, None)
    _, a = _robot_calibration(session, 1.0)
    _, b = _robot_calibration(session, 2.0)
    drift = rm.record_robot_model(
        session,
        station_id,
        shifted_robot(2.5),
        source="drift",
        who="check",
        parent_id=b,
        note="warm",
    ).id
    with pytest.raises(InvalidError) as refused:
        rm.activate_robot_model(session, a, "ann", "  ")
    assert refused.value.field == "why"
    with pytest.raises(ConflictError) as refused:
        rm.rollback_robot_model(session, station_id, "ann", "nothing yet")
    assert refused.value.field == "station"
    for model, who in ((a, "ann"), (b, "bob"), (drift, "cy")):
        rm.activate_robot_model(session, model, who, f"{who}'s model")
    with pytest.raises(ConflictError) as refused:
        rm.activate_robot_model(session, drift, "cy", "again")
    assert refused.value.field == "robot_model_id"
    row, robot = rm.robot_model_in_force(session, station_id)
    assert row is not None and row.id == drift and row.parent_id == b and row.source == "drift"
    assert row.calibration_id == rm.get_robot_model(session, b).calibration_id  # its parent's
    assert robot is not None and robot.chain.T_parent_joint[0][0, 3] == pytest.approx(
        shifted_robot(2.5).chain.T_parent_joint[0][0, 3]
    )
    rm.rollback_robot_model(session, station_id, "dan", "drift update was wrong")
    assert rm.robot_model_id_in_force(session, station_id) == b
    rm.rollback_robot_model(session, station_id, "dan", "back once more")
    assert rm.robot_model_id_in_force(session, station_id) == a
    # Before a came the nominal robot: that is back_to_nominal, with its loss stated.
    with pytest.raises(ConflictError) as refused:
        rm.rollback_robot_model(session, station_id, "dan", "and once more")
    assert refused.value.field == "station" and "back to nominal" in refused.value.message
    assert _events(session) == [
        ("activate", a, None, "ann's model"),
        ("activate", b, a, "bob's model"),
        ("activate", drift, b, "cy's model"),
        ("rollback", b, drift, "drift update was wrong"),
        ("rollback", a, b, "back once more"),
    ]
    models, events = rm.history(session, station_id)
    assert [m.id for m in models] == [a, b, drift] and len(events) == 5


def test_back_to_nominal_needs_the_predicted_loss_confirmed(session: Session) -> None:
    station_id = _station_id(session)
    config = load_station()
    with pytest.raises(ConflictError) as refused:
        rm.nominal_preview(session, station_id)
    assert refused.value.field == "station"
    hand_eye, model = _robot_calibration(session, 1.5)
    calibrations.activate(session, hand_eye, "ann", "robot calibrated")
    preview = rm.nominal_preview(session, station_id)
    # The chain is shifted rigidly: every flange and every point moves by exactly 1.5 mm.
    assert preview["robot_model_id"] == model
    assert preview["poses"] == 3 and preview["poses_from"] == "robot scans"
    for key in ("median", "rms", "max"):
        assert preview["flange_difference_mm"][key] == pytest.approx(1.5, abs=1e-9)
        assert preview["point_difference_mm"][key] == pytest.approx(1.5, abs=1e-9)
    assert preview["flange_error_mm"] == {"before": 0.0, "after": pytest.approx(1.5, abs=1e-9)}
    assert preview["hand_eye_calibration_id"] == hand_eye
    for wrong in (0.0, 1.4, 1.502, float("nan")):
        with pytest.raises(InvalidError) as refused:
            rm.back_to_nominal(session, station_id, "ann", "robot replaced", wrong)
        assert refused.value.field == "confirm_loss_mm"
        assert "1.500 mm" in refused.value.message
    with pytest.raises(InvalidError) as refused:
        rm.back_to_nominal(session, station_id, "ann", "", 1.5)
    assert refused.value.field == "why"
    rm.back_to_nominal(session, station_id, "ann", "robot replaced", 1.5)
    assert rm.robot_model_in_force(session, station_id) == (None, None)
    with pytest.raises(ConflictError):
        rm.back_to_nominal(session, station_id, "ann", "again", 1.5)
    # The hand-eye in force was solved through the model, now out of force: said so.
    (warning,) = rm.gauge_warnings(session, station_id)
    assert f"robot model {model}" in warning and "the nominal robot is in force" in warning
    # Rolling back undoes the nominal step; the hand-eye layer never moved.
    rm.rollback_robot_model(session, station_id, "bob", "nominal was a mistake")
    assert rm.robot_model_id_in_force(session, station_id) == model
    assert rm.gauge_warnings(session, station_id) == []
    flexible = get_sensor(session, station_id, config.flexible_sensor.name)
    assert calibrations.active_calibration_id(session, flexible.id) == hand_eye
    assert _events(session) == [
        ("activate", model, None, "robot calibrated"),
        ("nominal", None, model, "robot replaced"),
        ("rollback", model, None, "nominal was a mistake"),
    ]


def test_a_model_without_robot_scans_is_previewed_over_random_work_poses(
    session: Session,
) -> None:
    station_id = _station_id(session)
    model = rm.record_robot_model(session, station_id, shifted_robot(0.5), source="drift", who="t")
    rm.activate_robot_model(session, model.id, "t", "test")
    preview = rm.nominal_preview(session, station_id)
    assert preview["poses_from"] == "random work poses" and preview["poses"] == rm.PREVIEW_POSES
    assert preview["flange_difference_mm"]["max"] == pytest.approx(0.5, abs=1e-9)
    assert preview["point_difference_mm"] is None  # no hand-eye in force, no scan centres


def test_activating_a_robot_calibration_puts_both_layers_in_force(session: Session) -> None:
    station_id = _station_id(session)
    config = load_station()
    flexible = get_sensor(session, station_id, config.flexible_sensor.name)
    first, first_model = _robot_calibration(session, 1.0)
    hand_eye = calibrations.record_calibration(
        session, flexible, config.flexible_sensor.design_pose().tolist(),
        inputs={"robot_model_id": first_model}, result={}, residuals=[], residual_rms=None,
        warnings=[], who="t",
    ).id  # fmt: skip
    calibrations.activate(session, first, "ann", "commissioning")
    assert rm.robot_model_id_in_force(session, station_id) == first_model
    # A hand-eye solved through the model in force leaves the robot layer alone.
    calibrations.activate(session, hand_eye, "bob", "sensor replaced")
    assert rm.robot_model_id_in_force(session, station_id) == first_model
    assert rm.gauge_warnings(session, station_id) == []
    assert rm.solved_through(session, calibrations.get_calibration(session, first)) == first_model
    # Rolling the hand-eye back moves the hand-eye only.
    calibrations.rollback(session, flexible, "cy", "new sensor faulty")
    assert calibrations.active_calibration_id(session, flexible.id) == first
    assert rm.robot_model_id_in_force(session, station_id) == first_model
    assert _events(session) == [("activate", first_model, None, "commissioning")]


@pytest.mark.parametrize(
    ("kwargs", "field", "error"),
    [
        ({"source": "guess"}, "source", InvalidError),
        ({"source": "drift", "parent_id": 999}, "parent_id", NotFoundError),
    ],
)
def test_bad_robot_models_are_refused(
    session: Session, kwargs: dict[str, Any], field: str, error: type[Exception]
) -> None:
    with pytest.raises(error) as refused:
        rm.record_robot_model(session, _station_id(session), shifted_robot(1.0), who="t", **kwargs)
    assert refused.value.field == field  # type: ignore[attr-defined]
    with pytest.raises(NotFoundError) as missing:
        rm.activate_robot_model(session, 999, "t", "why")
    assert missing.value.field == "robot_model_id"
