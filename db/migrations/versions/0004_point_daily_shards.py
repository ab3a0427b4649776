"""``point_daily`` rows per point, day and shard: concurrent products stop queuing on
one row's lock (PostgreSQL adds a product to shard ``product id % 8``; SQLite keeps
shard 0). Existing rows become shard 0; readers sum a day's shards.

Revision ID: 0004_point_daily_shards
Revises: 0003_cmm_rollups
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004_point_daily_shards"
down_revision: str | None = "0003_cmm_rollups"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

AXES = ("x", "y", "z")


def upgrade() -> None:
    with op.batch_alter_table("point_daily") as batch:
        batch.add_column(
            sa.Column("shard", sa.Integer(), nullable=False, server_default=sa.text("0"))
        )
        batch.drop_constraint("pk_point_daily", type_="primary")
        batch.create_primary_key("pk_point_daily", ["point_id", "day", "shard"])


def downgrade() -> None:
    # Fold each point's day back into one row, then drop the shard.
    sums = ", ".join(f"sum({k}_{a}) AS {k}_{a}" for k in ("s", "ss") for a in AXES)
    extremes = ", ".join(f"min(min_{a}) AS min_{a}, max(max_{a}) AS max_{a}" for a in AXES)
    columns = ", ".join(f"{k}_{a}" for k in ("s", "ss", "min", "max") for a in AXES)
    op.execute(
        "CREATE TABLE point_daily_folded AS SELECT point_id, day, sum(n) AS n, sum(nok) AS nok, "
        f"{sums}, {extremes} FROM point_daily GROUP BY point_id, day"
    )
    op.execute("DELETE FROM point_daily")
    with op.batch_alter_table("point_daily") as batch:
        batch.drop_constraint("pk_point_daily", type_="primary")
        batch.drop_column("shard")
        batch.create_primary_key("pk_point_daily", ["point_id", "day"])
    op.execute(
        f"INSERT INTO point_daily (point_id, day, n, nok, {columns}) "
        f"SELECT point_id, day, n, nok, {columns} FROM point_daily_folded"
    )
    op.execute("DROP TABLE point_daily_folded")
