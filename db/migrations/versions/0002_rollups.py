"""Dashboard rollups: per point and day deviation sums; CMM rows carry their hybrid values.

Existing rows are backfilled from ``point_measurements``, so a store migrated with data
in it answers the same dashboards as one filled after the migration.

Revision ID: 0002_rollups
Revises: 0001_core
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002_rollups"
down_revision: str | None = "0001_core"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

AXES = ("x", "y", "z")


def _day(dialect: str) -> str:
    if dialect == "sqlite":
        return "strftime('%Y-%m-%d', measured_at)"
    return "to_char(timezone('UTC', measured_at), 'YYYY-MM-DD')"


def upgrade() -> None:
    op.create_table(
        "point_daily",
        sa.Column("point_id", sa.Integer(), nullable=False),
        sa.Column("day", sa.String(length=10), nullable=False),
        sa.Column("n", sa.Integer(), nullable=False),
        sa.Column("nok", sa.Integer(), nullable=False),
        *(sa.Column(f"{k}_{a}", sa.Float(), nullable=False) for k in ("s", "ss", "min", "max") for a in AXES),
        sa.ForeignKeyConstraint(["point_id"], ["feature_points.id"], name=op.f("fk_point_daily_point_id_feature_points"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("point_id", "day", name=op.f("pk_point_daily")),
    )
    with op.batch_alter_table("cmm_results", schema=None) as batch_op:
        batch_op.add_column(sa.Column("measured_at", sa.DateTime(timezone=True), nullable=True))
        for a in AXES:
            batch_op.add_column(sa.Column(f"hybrid_{a}", sa.Float(), nullable=True))

    dialect = op.get_bind().dialect.name
    sums = ", ".join(
        f"sum(dev_{a}), sum(dev_{a} * dev_{a})" for a in AXES
    )
    extremes = ", ".join(f"min(dev_{a}), max(dev_{a})" for a in AXES)
    columns = ", ".join(f"s_{a}, ss_{a}" for a in AXES) + ", " + ", ".join(f"min_{a}, max_{a}" for a in AXES)
    op.execute(
        f"INSERT INTO point_daily (point_id, day, n, nok, {columns}) "
        f"SELECT point_id, {_day(dialect)}, count(*), sum(CASE WHEN ok THEN 0 ELSE 1 END), "
        f"{sums}, {extremes} FROM point_measurements GROUP BY point_id, {_day(dialect)}"
    )
    for column, source in (("measured_at", "measured_at"), *((f"hybrid_{a}", f"comp_{a}") for a in AXES)):
        op.execute(
            f"UPDATE cmm_results SET {column} = (SELECT pm.{source} FROM point_measurements pm "
            "WHERE pm.product_id = cmm_results.product_id AND pm.point_id = cmm_results.point_id)"
        )
    with op.batch_alter_table("cmm_results", schema=None) as batch_op:
        batch_op.alter_column("measured_at", existing_type=sa.DateTime(timezone=True), nullable=False)
        for a in AXES:
            batch_op.alter_column(f"hybrid_{a}", existing_type=sa.Float(), nullable=False)
        batch_op.create_index("ix_cmm_results_point_measured", ["point_id", "measured_at"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("cmm_results", schema=None) as batch_op:
        batch_op.drop_index("ix_cmm_results_point_measured")
        for a in ("z", "y", "x"):
            batch_op.drop_column(f"hybrid_{a}")
        batch_op.drop_column("measured_at")
    op.drop_table("point_daily")
