"""Signed promotion records (a monotonic counter agents check), and fencing tokens of leases.

Revision ID: 0004
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"


def upgrade() -> None:
    with op.batch_alter_table("models") as batch:
        batch.add_column(sa.Column("promotion_seq", sa.Integer(), nullable=True))
        batch.add_column(sa.Column("promotion_kind", sa.String(length=16), nullable=True))
        batch.add_column(sa.Column("promotion_signature", sa.String(length=200), nullable=True))
    with op.batch_alter_table("leases") as batch:
        batch.add_column(sa.Column("token", sa.Integer(), nullable=False, server_default="0"))


def downgrade() -> None:
    with op.batch_alter_table("leases") as batch:
        batch.drop_column("token")
    with op.batch_alter_table("models") as batch:
        batch.drop_column("promotion_signature")
        batch.drop_column("promotion_kind")
        batch.drop_column("promotion_seq")
