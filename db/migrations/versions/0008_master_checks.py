"""Master-part checks: ``master_references`` (a master part's points in the base frame as
the calibrations in force measured them, recorded after commissioning) and
``master_checks`` (one check of the stationary sensors against a reference: each sensor's
motion, the verdict against its limit, the proposed update, an alarm when it is not
plausible, and the stationary calibrations put in force when it was applied).

Upgrade adds both tables (nothing to migrate: no check existed); downgrade drops them, and
the stationary calibrations that applied checks made stay, their ``inputs`` naming the
check by its plain number.

Revision ID: 0008_master_checks
Revises: 0007_msa_studies
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0008_master_checks"
down_revision: str | None = "0007_msa_studies"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

Stamp = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "master_references",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("station_id", sa.Integer(), nullable=False),
        sa.Column("serial", sa.String(length=100), nullable=False),
        sa.Column("loads", sa.Integer(), nullable=False),
        sa.Column("points", sa.JSON(), nullable=False),
        sa.Column("calibration_ids", sa.JSON(), nullable=False),
        sa.Column("robot_model_id", sa.Integer(), nullable=True),
        sa.Column("why", sa.Text(), nullable=False),
        sa.Column("created_by", sa.String(length=100), nullable=False),
        sa.Column("created_at", Stamp, nullable=False),
        sa.ForeignKeyConstraint(
            ["station_id"],
            ["stations.id"],
            name=op.f("fk_master_references_station_id_stations"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_master_references")),
    )
    op.create_index(
        op.f("ix_master_references_station_id"), "master_references", ["station_id"], unique=False
    )
    op.create_table(
        "master_checks",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("station_id", sa.Integer(), nullable=False),
        sa.Column("reference_id", sa.Integer(), nullable=False),
        sa.Column("loads", sa.Integer(), nullable=False),
        sa.Column("calibration_ids", sa.JSON(), nullable=False),
        sa.Column("limit_mm", sa.Float(), nullable=False),
        sa.Column("verdict", sa.String(length=10), nullable=False),
        sa.Column("shift_max_mm", sa.Float(), nullable=False),
        sa.Column("flexible_residual_rms_mm", sa.Float(), nullable=False),
        sa.Column("plausible", sa.Boolean(), nullable=False),
        sa.Column("alarm", sa.Text(), nullable=False),
        sa.Column("result", sa.JSON(), nullable=False),
        sa.Column("proposed", sa.JSON(), nullable=False),
        sa.Column("applied_calibration_ids", sa.JSON(), nullable=True),
        sa.Column("applied_by", sa.String(length=100), nullable=True),
        sa.Column("applied_at", Stamp, nullable=True),
        sa.Column("created_by", sa.String(length=100), nullable=False),
        sa.Column("created_at", Stamp, nullable=False),
        sa.ForeignKeyConstraint(
            ["reference_id"],
            ["master_references.id"],
            name=op.f("fk_master_checks_reference_id_master_references"),
        ),
        sa.ForeignKeyConstraint(
            ["station_id"],
            ["stations.id"],
            name=op.f("fk_master_checks_station_id_stations"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_master_checks")),
    )
    op.create_index(
        op.f("ix_master_checks_station_id"), "master_checks", ["station_id"], unique=False
    )


def downgrade() -> None:
    op.drop_index(op.f("ix_master_checks_station_id"), table_name="master_checks")
    op.drop_table("master_checks")
    op.drop_index(op.f("ix_master_references_station_id"), table_name="master_references")
    op.drop_table("master_references")
