"""Canary rollouts: a gate-passing model on a share of the robots first, and what was decided.

Revision ID: 0006
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"


def upgrade() -> None:
    op.create_table(
        "canaries",
        sa.Column("version", sa.String(length=64), nullable=False),
        sa.Column("base_version", sa.String(length=64), nullable=False),
        sa.Column("robots", sa.JSON(), nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("started_at", sa.Float(), nullable=False),
        sa.Column("decided_at", sa.Float(), nullable=True),
        sa.Column("min_grasps", sa.Integer(), nullable=False),
        sa.Column("max_grasps", sa.Integer(), nullable=False),
        sa.Column("alpha", sa.Float(), nullable=False),
        sa.Column("looks", sa.Integer(), nullable=False, server_default="0"),
        sa.Column("figures", sa.JSON(), nullable=True),
        sa.Column("reason", sa.String(length=500), nullable=False),
        sa.PrimaryKeyConstraint("version"),
    )


def downgrade() -> None:
    """Back to 0005: refused while a model is in canary (0005 knows no canary: that model would stay
    there forever, on its robots); decided canaries go, their decisions stay in their models' notes."""
    waiting = (
        op.get_bind().execute(sa.text("SELECT count(*) FROM models WHERE status = 'canary'")).scalar_one()
    )
    if waiting:
        raise RuntimeError(
            f"{waiting} model(s) in canary: let the canary decide (or promote or roll back by hand) first"
        )
    op.drop_table("canaries")
