"""0005_robot_layer: a store made before the robot layer keeps its history.

At 0004 the store holds what the old code wrote: a robot calibration R (its robot model
inside ``result["robot"]``) activated at commissioning, a plain hand-eye F after it
(which took the robot model out of force), then a rollback to R; one product judged under
R and one under F. After the upgrade R's model is a robot model, the three activations
are the robot layer's (activate, nominal, rollback, with their who, why and time), the
model is in force, and the product judged under R names it; no product loses a point.
Down again, the layer goes and the rest stays.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import pytest
import sqlalchemy as sa
from sqlalchemy import func, inspect, select

from backend.services.stations import import_station, spec_from_yaml
from db.migrate import downgrade, upgrade
from db.models import ActivationEvent, ActiveRobotModel, PointMeasurement, Product, RobotModel
from db.session import make_engine, make_sessionmaker, transaction
from tests.services.station_builder import FLEXIBLE, station_yaml

BEFORE, HEAD = "0004_point_daily_shards", "0005_robot_layer"
ROBOT = {"chain": "as identified", "expected_flange_error_mm": 0.02}
EYE = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
AT = [datetime(2026, 12, 1, 8 + k, tzinfo=UTC) for k in range(6)]

metadata = sa.MetaData()
calibrations = sa.Table(
    "calibrations", metadata,
    sa.Column("id", sa.Integer, primary_key=True),
    *(sa.Column(c, sa.Integer) for c in ("station_id", "sensor_id")),
    sa.Column("kind", sa.String), sa.Column("T", sa.JSON), sa.Column("inputs", sa.JSON),
    sa.Column("result", sa.JSON), sa.Column("residuals", sa.JSON),
    sa.Column("warnings", sa.JSON), sa.Column("created_by", sa.String),
    sa.Column("created_at", sa.DateTime(timezone=True)),
)  # fmt: skip
events = sa.Table(
    "activation_events", metadata,
    *(sa.Column(c, sa.Integer) for c in ("station_id", "sensor_id", "activated_id", "previous_id")),
    *(sa.Column(c, sa.String) for c in ("subject", "action", "who", "why")),
    sa.Column("at", sa.DateTime(timezone=True)),
)  # fmt: skip
active = sa.Table(
    "active_calibrations", metadata, sa.Column("sensor_id", sa.Integer),
    sa.Column("calibration_id", sa.Integer),
)  # fmt: skip
products = sa.Table(
    "products", metadata, sa.Column("id", sa.Integer, primary_key=True),
    *(sa.Column(c, sa.Integer) for c in ("station_id", "cycle")),
    *(sa.Column(c, sa.String) for c in ("serial", "request_hash")), sa.Column("ok", sa.Boolean),
    *(sa.Column(c, sa.DateTime(timezone=True)) for c in ("measured_at", "received_at")),
    *(sa.Column(c, sa.JSON) for c in ("T_work_base", "rps_residuals", "calibration_ids", "raw")),
)  # fmt: skip
VALUES = tuple(f"{k}_{a}" for k in ("raw", "base", "work", "comp", "dev") for a in "xyz")
points = sa.Table(
    "point_measurements", metadata,
    *(sa.Column(c, sa.Integer) for c in ("product_id", "point_id", "calibration_id")),
    sa.Column("measured_at", sa.DateTime(timezone=True)), sa.Column("ok", sa.Boolean),
    *(sa.Column(c, sa.Float) for c in VALUES),
)  # fmt: skip


def _seed_at_0004(url: str) -> dict[str, Any]:
    upgrade(url, BEFORE)
    engine = make_engine(url)
    with transaction(make_sessionmaker(engine)) as session:
        station = import_station(session, spec_from_yaml(station_yaml())).id
    with engine.begin() as c:
        sensor = c.execute(sa.text(f"SELECT id FROM sensors WHERE name = '{FLEXIBLE}'")).scalar()
        point = c.execute(
            sa.text(f"SELECT min(id) FROM feature_points WHERE sensor_id = {sensor}")
        ).scalar()

        def calibration(kind: str, result: dict[str, Any], at: datetime, who: str) -> int:
            made = c.execute(
                calibrations.insert().values(
                    station_id=station,
                    sensor_id=sensor,
                    kind=kind,
                    T=EYE,
                    inputs={},
                    result=result,
                    residuals=[],
                    warnings=[],
                    created_by=who,
                    created_at=at,
                )
            )
            return int(made.inserted_primary_key[0])

        robot = calibration("robot", {"robot": ROBOT}, AT[0], "hvi run")
        hand_eye = calibration("flexible", {}, AT[2], "tech")
        steps = [
            ("activate", robot, None, "hvi run", "commissioning", AT[1]),
            ("activate", hand_eye, robot, "tech", "sensor replaced", AT[3]),
            ("rollback", robot, hand_eye, "lead", "products went NOK", AT[5]),
        ]
        for action, activated, previous, who, why, at in steps:
            c.execute(
                events.insert().values(
                    station_id=station,
                    subject="calibration",
                    action=action,
                    sensor_id=sensor,
                    activated_id=activated,
                    previous_id=previous,
                    who=who,
                    why=why,
                    at=at,
                )
            )
        c.execute(active.insert().values(sensor_id=sensor, calibration_id=robot))
        judged = {}
        for serial, calibration_id, at in (("P1", robot, AT[1]), ("P2", hand_eye, AT[4])):
            made = c.execute(
                products.insert().values(
                    station_id=station,
                    serial=serial,
                    cycle=1,
                    measured_at=at,
                    received_at=at,
                    ok=True,
                    T_work_base=EYE,
                    rps_residuals={},
                    calibration_ids={FLEXIBLE: calibration_id},
                    raw={},
                    request_hash="h",
                )
            )
            judged[serial] = int(made.inserted_primary_key[0])
            c.execute(
                points.insert().values(
                    product_id=judged[serial],
                    point_id=point,
                    calibration_id=calibration_id,
                    measured_at=at,
                    ok=True,
                    **dict.fromkeys(VALUES, 0.0),
                )
            )
    engine.dispose()
    return {"station": station, "robot": robot, "hand_eye": hand_eye, "products": judged}


def _same_time(a: datetime, b: datetime) -> bool:
    a = a if a.tzinfo is not None else a.replace(tzinfo=UTC)  # SQLite keeps no zone
    return a == b


def test_the_robot_layer_is_made_from_the_history(database_url: str) -> None:
    seeded = _seed_at_0004(database_url)
    upgrade(database_url, HEAD)
    engine = make_engine(database_url)
    with make_sessionmaker(engine)() as session:
        (model,) = session.scalars(select(RobotModel)).all()
        robot_events = session.scalars(
            select(ActivationEvent)
            .where(ActivationEvent.subject == "robot")
            .order_by(ActivationEvent.id)
        ).all()
        pointer = [
            (a.station_id, a.robot_model_id) for a in session.scalars(select(ActiveRobotModel))
        ]
        judged = {p.id: p.robot_model_id for p in session.scalars(select(Product))}
        kept_points = session.scalar(select(func.count()).select_from(PointMeasurement))
        old_events = session.scalar(
            select(func.count()).where(ActivationEvent.subject == "calibration")
        )
        assert model.source == "identified" and model.calibration_id == seeded["robot"]
        assert model.parent_id is None and model.drift_check_id is None
        assert model.model == ROBOT and model.note == ""
        assert model.created_by == "hvi run" and _same_time(model.created_at, AT[0])
        m = model.id
        assert [
            (e.action, e.activated_id, e.previous_id, e.who, e.why, e.sensor_id)
            for e in robot_events
        ] == [
            ("activate", m, None, "hvi run", "commissioning", None),
            ("nominal", None, m, "tech", "sensor replaced", None),
            ("rollback", m, None, "lead", "products went NOK", None),
        ]
        assert [
            _same_time(e.at, at) for e, at in zip(robot_events, (AT[1], AT[3], AT[5]), strict=True)
        ] == [True] * 3
    engine.dispose()
    assert pointer == [(seeded["station"], m)]
    assert judged == {seeded["products"]["P1"]: m, seeded["products"]["P2"]: None}
    assert old_events == 3  # the flexible sensor's own history is kept as it was
    assert kept_points == 2  # products keep their points (no table rebuilt under them)

    downgrade(database_url, BEFORE)
    engine = make_engine(database_url)
    tables = set(inspect(engine).get_table_names())
    columns = {c["name"] for c in inspect(engine).get_columns("products")}
    nullable = {c["name"]: c["nullable"] for c in inspect(engine).get_columns("activation_events")}
    with engine.connect() as c:
        assert c.execute(sa.text("SELECT count(*) FROM point_measurements")).scalar() == 2
        left = c.execute(
            sa.text("SELECT subject, count(*) FROM activation_events GROUP BY subject")
        ).all()
    engine.dispose()
    assert not {"robot_models", "active_robot_models"} & tables
    assert "robot_model_id" not in columns and nullable["activated_id"] is False
    assert [tuple(r) for r in left] == [("calibration", 3)]
    upgrade(database_url, HEAD)  # and up again, from the same history
    engine = make_engine(database_url)
    with engine.connect() as c:
        assert c.execute(sa.text("SELECT count(*) FROM robot_models")).scalar() == 1
        assert (
            c.execute(
                sa.text("SELECT count(*) FROM activation_events WHERE subject = 'robot'")
            ).scalar()
            == 3
        )
    engine.dispose()


@pytest.mark.sqlite_only
def test_a_store_without_robot_calibrations_gets_an_empty_layer(database_url: str) -> None:
    upgrade(database_url, BEFORE)
    engine = make_engine(database_url)
    with transaction(make_sessionmaker(engine)) as session:
        import_station(session, spec_from_yaml(station_yaml()))
    engine.dispose()
    upgrade(database_url, HEAD)
    engine = make_engine(database_url)
    with engine.connect() as c:
        for table in ("robot_models", "active_robot_models"):
            assert c.execute(sa.text(f"SELECT count(*) FROM {table}")).scalar() == 0
    engine.dispose()
