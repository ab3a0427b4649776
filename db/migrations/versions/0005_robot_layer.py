"""The robot model as its own layer of the calibration state: ``robot_models`` (write-once)
and ``active_robot_models`` (the station's pointer; no row = the nominal robot), the robot
layer's activation events (``subject="robot"``; ``activated_id`` NULL = back to the nominal
robot) and ``products.robot_model_id`` (a plain integer: the column is added in place,
where a foreign key would make SQLite rebuild ``products`` and cascade-delete its points).

Upgrade keeps the history: every ``kind="robot"`` calibration gets its robot model
(source ``"identified"``, its ``result["robot"]``, creator and time copied); the flexible
sensor's activation events are replayed on the robot layer (same who, why and time): an
event that put a robot calibration in force puts its robot model in force (``activate``
or ``rollback`` as it was), one that put a plain hand-eye in force after a robot
calibration puts the nominal robot back (``nominal``), as the store then judged
products; the pointer is the robot model of the flexible sensor's calibration in force
if it is of kind robot. Products judged with a robot calibration get its robot model.

Downgrade drops the layer: the robot model in force then follows the flexible sensor's
calibration in force again, and robot models that no robot calibration carries (drift
updates) are lost.

Revision ID: 0005_robot_layer
Revises: 0004_point_daily_shards
"""

from collections.abc import Sequence
from typing import Any

import sqlalchemy as sa
from alembic import op

revision: str = "0005_robot_layer"
down_revision: str | None = "0004_point_daily_shards"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

Stamp = sa.DateTime(timezone=True)

calibrations = sa.table(
    "calibrations",
    sa.column("id", sa.Integer),
    sa.column("station_id", sa.Integer),
    sa.column("sensor_id", sa.Integer),
    sa.column("kind", sa.String),
    sa.column("result", sa.JSON),
    sa.column("created_by", sa.String),
    sa.column("created_at", Stamp),
)
sensors = sa.table(
    "sensors",
    sa.column("id", sa.Integer),
    sa.column("station_id", sa.Integer),
    sa.column("kind", sa.String),
)
events = sa.table(
    "activation_events",
    sa.column("id", sa.Integer),
    sa.column("station_id", sa.Integer),
    sa.column("subject", sa.String),
    sa.column("action", sa.String),
    sa.column("sensor_id", sa.Integer),
    sa.column("activated_id", sa.Integer),
    sa.column("previous_id", sa.Integer),
    sa.column("who", sa.String),
    sa.column("why", sa.Text),
    sa.column("at", Stamp),
)
active_calibrations = sa.table(
    "active_calibrations",
    sa.column("sensor_id", sa.Integer),
    sa.column("calibration_id", sa.Integer),
)


def upgrade() -> None:
    robot_models = op.create_table(
        "robot_models",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("station_id", sa.Integer(), nullable=False),
        sa.Column("source", sa.String(length=20), nullable=False),
        sa.Column("calibration_id", sa.Integer(), nullable=True),
        sa.Column("parent_id", sa.Integer(), nullable=True),
        sa.Column("drift_check_id", sa.Integer(), nullable=True),
        sa.Column("model", sa.JSON(), nullable=False),
        sa.Column("note", sa.Text(), nullable=False),
        sa.Column("created_by", sa.String(length=100), nullable=False),
        sa.Column("created_at", Stamp, nullable=False),
        sa.ForeignKeyConstraint(
            ["calibration_id"],
            ["calibrations.id"],
            name=op.f("fk_robot_models_calibration_id_calibrations"),
        ),
        sa.ForeignKeyConstraint(
            ["parent_id"], ["robot_models.id"], name=op.f("fk_robot_models_parent_id_robot_models")
        ),
        sa.ForeignKeyConstraint(
            ["station_id"],
            ["stations.id"],
            name=op.f("fk_robot_models_station_id_stations"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_robot_models")),
    )
    op.create_index(
        op.f("ix_robot_models_station_id"), "robot_models", ["station_id"], unique=False
    )
    active = op.create_table(
        "active_robot_models",
        sa.Column("station_id", sa.Integer(), nullable=False),
        sa.Column("robot_model_id", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(
            ["robot_model_id"],
            ["robot_models.id"],
            name=op.f("fk_active_robot_models_robot_model_id_robot_models"),
        ),
        sa.ForeignKeyConstraint(
            ["station_id"],
            ["stations.id"],
            name=op.f("fk_active_robot_models_station_id_stations"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("station_id", name=op.f("pk_active_robot_models")),
    )
    with op.batch_alter_table("activation_events") as batch:
        batch.alter_column("activated_id", existing_type=sa.Integer(), nullable=True)
    # A plain column, added in place: rebuilding ``products`` (SQLite's batch mode) would
    # delete every point row with it (ON DELETE CASCADE).
    op.add_column("products", sa.Column("robot_model_id", sa.Integer(), nullable=True))
    _migrate_history(robot_models, active)


def _migrate_history(robot_models: Any, active: Any) -> None:
    bind = op.get_bind()
    model_of: dict[int, int] = {}  # robot calibration id -> its robot model id
    for row in bind.execute(
        sa.select(calibrations).where(calibrations.c.kind == "robot").order_by(calibrations.c.id)
    ):
        inserted = bind.execute(
            robot_models.insert().values(
                station_id=row.station_id,
                source="identified",
                calibration_id=row.id,
                parent_id=None,
                drift_check_id=None,
                model=row.result["robot"],
                note="",
                created_by=row.created_by,
                created_at=row.created_at,
            )
        )
        key = inserted.inserted_primary_key
        assert key is not None
        model_of[row.id] = int(key[0])
    if not model_of:
        return
    flexible = bind.execute(
        sa.select(sensors.c.id, sensors.c.station_id).where(sensors.c.kind == "flexible")
    ).all()
    for sensor_id, station_id in flexible:
        current: int | None = None
        for event in bind.execute(
            sa.select(events)
            .where(events.c.subject == "calibration", events.c.sensor_id == sensor_id)
            .order_by(events.c.id)
        ):
            target = model_of.get(event.activated_id)
            if target is None and current is None:
                continue  # a hand-eye over a hand-eye: the nominal robot stays
            action = event.action if target is not None else "nominal"
            if target == current:
                continue  # the same robot model again
            bind.execute(
                events.insert().values(
                    station_id=station_id,
                    subject="robot",
                    action=action,
                    sensor_id=None,
                    activated_id=target,
                    previous_id=current,
                    who=event.who,
                    why=event.why,
                    at=event.at,
                )
            )
            current = target
        in_force = bind.execute(
            sa.select(active_calibrations.c.calibration_id).where(
                active_calibrations.c.sensor_id == sensor_id
            )
        ).scalar()
        if in_force in model_of:
            bind.execute(
                active.insert().values(station_id=station_id, robot_model_id=model_of[in_force])
            )
    # A product's flexible points name the calibration they were judged with.
    op.execute(
        "UPDATE products SET robot_model_id = (SELECT min(rm.id) FROM robot_models rm "
        "JOIN point_measurements pm ON pm.calibration_id = rm.calibration_id "
        "WHERE pm.product_id = products.id AND rm.source = 'identified') "
        "WHERE EXISTS (SELECT 1 FROM point_measurements pm JOIN robot_models rm "
        "ON pm.calibration_id = rm.calibration_id WHERE pm.product_id = products.id)"
    )


def downgrade() -> None:
    op.execute("DELETE FROM activation_events WHERE subject = 'robot'")
    op.drop_column("products", "robot_model_id")
    with op.batch_alter_table("activation_events") as batch:
        batch.alter_column("activated_id", existing_type=sa.Integer(), nullable=False)
    op.drop_table("active_robot_models")
    op.drop_index(op.f("ix_robot_models_station_id"), table_name="robot_models")
    op.drop_table("robot_models")
