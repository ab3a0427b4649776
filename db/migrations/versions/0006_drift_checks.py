"""Drift checks: ``drift_checks``, one row per check of the robot model in force against the
standard spheres (its scans, residuals, verdict against its limit, the update it proposes,
an alarm when that update is not plausible, and what was put in force when it was applied).

Upgrade adds the table (nothing to migrate: no check existed); downgrade drops it, and the
robot models that drift checks made keep their ``drift_check_id`` as a plain number.

Revision ID: 0006_drift_checks
Revises: 0005_robot_layer
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006_drift_checks"
down_revision: str | None = "0005_robot_layer"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

Stamp = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "drift_checks",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("station_id", sa.Integer(), nullable=False),
        sa.Column("robot_model_id", sa.Integer(), nullable=False),
        sa.Column("hand_eye_calibration_id", sa.Integer(), nullable=False),
        sa.Column("scans", sa.JSON(), nullable=False),
        sa.Column("limit_mm", sa.Float(), nullable=False),
        sa.Column("verdict", sa.String(length=10), nullable=False),
        sa.Column("residual_rms_mm", sa.Float(), nullable=False),
        sa.Column("residual_max_mm", sa.Float(), nullable=False),
        sa.Column("residual_rms_after_mm", sa.Float(), nullable=False),
        sa.Column("plausible", sa.Boolean(), nullable=False),
        sa.Column("alarm", sa.Text(), nullable=False),
        sa.Column("result", sa.JSON(), nullable=False),
        sa.Column("proposed", sa.JSON(), nullable=False),
        sa.Column("applied_robot_model_id", sa.Integer(), nullable=True),
        sa.Column("applied_calibration_id", sa.Integer(), nullable=True),
        sa.Column("applied_by", sa.String(length=100), nullable=True),
        sa.Column("applied_at", Stamp, nullable=True),
        sa.Column("created_by", sa.String(length=100), nullable=False),
        sa.Column("created_at", Stamp, nullable=False),
        sa.ForeignKeyConstraint(
            ["applied_calibration_id"],
            ["calibrations.id"],
            name=op.f("fk_drift_checks_applied_calibration_id_calibrations"),
        ),
        sa.ForeignKeyConstraint(
            ["applied_robot_model_id"],
            ["robot_models.id"],
            name=op.f("fk_drift_checks_applied_robot_model_id_robot_models"),
        ),
        sa.ForeignKeyConstraint(
            ["hand_eye_calibration_id"],
            ["calibrations.id"],
            name=op.f("fk_drift_checks_hand_eye_calibration_id_calibrations"),
        ),
        sa.ForeignKeyConstraint(
            ["robot_model_id"],
            ["robot_models.id"],
            name=op.f("fk_drift_checks_robot_model_id_robot_models"),
        ),
        sa.ForeignKeyConstraint(
            ["station_id"],
            ["stations.id"],
            name=op.f("fk_drift_checks_station_id_stations"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_drift_checks")),
    )
    op.create_index(
        op.f("ix_drift_checks_station_id"), "drift_checks", ["station_id"], unique=False
    )


def downgrade() -> None:
    op.drop_index(op.f("ix_drift_checks_station_id"), table_name="drift_checks")
    op.drop_table("drift_checks")
