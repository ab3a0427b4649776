"""A calibration's inputs in their own table, ``calibration_inputs`` (one row per
calibration, its primary key the calibration's id): a stationary calibration's inputs carry
both target images (base64, about 1.5 MB), and in the calibration's row they made every
read of the row's later columns walk them (SQLite keeps a row's columns in order, a large
value in a chain of overflow pages; ingest's "what is in force" read ``created_at`` of 11
such rows a product: 15 MB).

Upgrade copies every calibration's inputs over as stored (the same JSON text) and drops
the column (SQLite: ``ALTER TABLE ... DROP COLUMN``, in place; rebuilding ``calibrations``
would have to drop a table that points, products and pointers reference). Downgrade puts
the column back at the end of the row with each calibration's inputs and drops the table;
on SQLite the column comes back ``NOT NULL DEFAULT '{}'`` (adding a NOT NULL column in
place needs a default; every row gets its inputs).

Revision ID: 0009_calibration_inputs
Revises: 0008_master_checks
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0009_calibration_inputs"
down_revision: str | None = "0008_master_checks"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "calibration_inputs",
        sa.Column("calibration_id", sa.Integer(), nullable=False),
        sa.Column("inputs", sa.JSON(), nullable=False),
        sa.ForeignKeyConstraint(
            ["calibration_id"],
            ["calibrations.id"],
            name=op.f("fk_calibration_inputs_calibration_id_calibrations"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("calibration_id", name=op.f("pk_calibration_inputs")),
    )
    op.execute(
        "INSERT INTO calibration_inputs (calibration_id, inputs) "
        "SELECT id, inputs FROM calibrations"
    )
    op.drop_column("calibrations", "inputs")


def downgrade() -> None:
    sqlite = op.get_bind().dialect.name == "sqlite"
    op.add_column(
        "calibrations",
        sa.Column(
            "inputs",
            sa.JSON(),
            nullable=not sqlite,
            server_default=sa.text("'{}'") if sqlite else None,
        ),
    )
    op.execute(
        "UPDATE calibrations SET inputs = (SELECT ci.inputs FROM calibration_inputs ci "
        "WHERE ci.calibration_id = calibrations.id) "
        "WHERE id IN (SELECT calibration_id FROM calibration_inputs)"
    )
    if not sqlite:
        op.execute("UPDATE calibrations SET inputs = '{}' WHERE inputs IS NULL")
        op.alter_column("calibrations", "inputs", existing_type=sa.JSON(), nullable=False)
    op.drop_table("calibration_inputs")
