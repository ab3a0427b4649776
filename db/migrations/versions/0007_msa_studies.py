"""MSA studies: ``msa_studies``, one row per measurement system analysis over stored
products (a Type-1 study of a master part, or a gauge R&R of p parts x r repeats), with
its result per point and axis and its worst verdict.

Upgrade adds the table (nothing to migrate: no study existed); downgrade drops it, and
the products it names stay as they were.

Revision ID: 0007_msa_studies
Revises: 0006_drift_checks
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0007_msa_studies"
down_revision: str | None = "0006_drift_checks"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

Stamp = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "msa_studies",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("station_id", sa.Integer(), nullable=False),
        sa.Column("study", sa.String(length=10), nullable=False),
        sa.Column("product_ids", sa.JSON(), nullable=False),
        sa.Column("reference_mm", sa.JSON(), nullable=True),
        sa.Column("tolerance_mm", sa.Float(), nullable=True),
        sa.Column("result", sa.JSON(), nullable=False),
        sa.Column("verdict", sa.String(length=20), nullable=False),
        sa.Column("note", sa.Text(), nullable=False),
        sa.Column("created_by", sa.String(length=100), nullable=False),
        sa.Column("created_at", Stamp, nullable=False),
        sa.ForeignKeyConstraint(
            ["station_id"],
            ["stations.id"],
            name=op.f("fk_msa_studies_station_id_stations"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_msa_studies")),
    )
    op.create_index(
        op.f("ix_msa_studies_station_id"), "msa_studies", ["station_id"], unique=False
    )


def downgrade() -> None:
    op.drop_index(op.f("ix_msa_studies_station_id"), table_name="msa_studies")
    op.drop_table("msa_studies")
