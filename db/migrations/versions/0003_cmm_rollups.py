"""Per point and day sums over the CMM'd products, for the correlation dashboard.

Existing CMM results are backfilled (with ``h`` = hybrid - nominal, ``c`` = CMM - nominal).

Revision ID: 0003_cmm_rollups
Revises: 0002_rollups
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003_cmm_rollups"
down_revision: str | None = "0002_rollups"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

AXES = ("x", "y", "z")
SUMS = ("sh", "sc", "shh", "scc", "shc")


def upgrade() -> None:
    op.create_table(
        "cmm_daily",
        sa.Column("point_id", sa.Integer(), nullable=False),
        sa.Column("day", sa.String(length=10), nullable=False),
        sa.Column("n", sa.Integer(), nullable=False),
        *(sa.Column(f"{k}_{a}", sa.Float(), nullable=False) for k in SUMS for a in AXES),
        sa.ForeignKeyConstraint(["point_id"], ["feature_points.id"], name=op.f("fk_cmm_daily_point_id_feature_points"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("point_id", "day", name=op.f("pk_cmm_daily")),
    )
    if op.get_bind().dialect.name == "sqlite":
        day = "strftime('%Y-%m-%d', c.measured_at)"
    else:
        day = "to_char(timezone('UTC', c.measured_at), 'YYYY-MM-DD')"
    h = {a: f"(c.hybrid_{a} - f.nominal_{a})" for a in AXES}
    m = {a: f"(c.{a} - f.nominal_{a})" for a in AXES}
    sums = {
        "sh": lambda a: f"sum({h[a]})",
        "sc": lambda a: f"sum({m[a]})",
        "shh": lambda a: f"sum({h[a]} * {h[a]})",
        "scc": lambda a: f"sum({m[a]} * {m[a]})",
        "shc": lambda a: f"sum({h[a]} * {m[a]})",
    }
    columns = ", ".join(f"{k}_{a}" for k in SUMS for a in AXES)
    values = ", ".join(sums[k](a) for k in SUMS for a in AXES)
    op.execute(
        f"INSERT INTO cmm_daily (point_id, day, n, {columns}) "
        f"SELECT c.point_id, {day}, count(*), {values} FROM cmm_results c "
        f"JOIN feature_points f ON f.id = c.point_id GROUP BY c.point_id, {day}"
    )


def downgrade() -> None:
    op.drop_table("cmm_daily")
