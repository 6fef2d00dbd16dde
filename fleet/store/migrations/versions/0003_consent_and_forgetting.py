"""Home owners' consent and retention, robot hardware and status, tainted models, forget records.

Revision ID: 0003
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"


def upgrade() -> None:
    with op.batch_alter_table("homes") as batch:
        batch.add_column(sa.Column("consent_by", sa.String(length=200), nullable=True))
        batch.add_column(sa.Column("consent_at", sa.Float(), nullable=True))
        batch.add_column(sa.Column("consent_scope", sa.JSON(), nullable=True))
        batch.add_column(sa.Column("consent_expires", sa.Float(), nullable=True))
        batch.add_column(sa.Column("consent_withdrawn_at", sa.Float(), nullable=True))
        batch.add_column(sa.Column("retention_days", sa.Float(), nullable=True))
    with op.batch_alter_table("robots") as batch:
        batch.add_column(sa.Column("hardware", sa.String(length=500), nullable=False, server_default=""))
        batch.add_column(sa.Column("status", sa.String(length=32), nullable=False, server_default="active"))
    with op.batch_alter_table("models") as batch:
        batch.add_column(sa.Column("tainted", sa.Boolean(), nullable=False, server_default=sa.false()))
        batch.add_column(sa.Column("taint_note", sa.String(length=500), nullable=False, server_default=""))
    op.create_table(
        "forget_records",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("home_id", sa.String(length=64), nullable=False),
        sa.Column("reason", sa.String(length=32), nullable=False),
        sa.Column("requested_by", sa.String(length=200), nullable=False),
        sa.Column("at", sa.Float(), nullable=False),
        sa.Column("episodes_deleted", sa.Integer(), nullable=False),
        sa.Column("blobs_deleted", sa.Integer(), nullable=False),
        sa.Column("bytes_deleted", sa.Integer(), nullable=False),
        sa.Column("models_tainted", sa.JSON(), nullable=False),
        sa.Column("note", sa.String(length=500), nullable=False),
        sa.PrimaryKeyConstraint("id"),
    )
    op.create_index(op.f("ix_forget_records_home_id"), "forget_records", ["home_id"], unique=False)


def downgrade() -> None:
    op.drop_index(op.f("ix_forget_records_home_id"), table_name="forget_records")
    op.drop_table("forget_records")
    with op.batch_alter_table("models") as batch:
        batch.drop_column("taint_note")
        batch.drop_column("tainted")
    with op.batch_alter_table("robots") as batch:
        batch.drop_column("status")
        batch.drop_column("hardware")
    with op.batch_alter_table("homes") as batch:
        for column in (
            "retention_days",
            "consent_withdrawn_at",
            "consent_expires",
            "consent_scope",
            "consent_at",
            "consent_by",
        ):
            batch.drop_column(column)
