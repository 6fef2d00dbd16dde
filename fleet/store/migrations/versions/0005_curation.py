"""Curation: flagged episodes, relabelled ones (the robot's label kept), and the log of every change;
the fields a folder export does not carry may be unknown for an imported episode; the index that
exports walk episodes by.

Revision ID: 0005
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"

# Unknown for episodes imported from a folder export (fleet/store/importer.py).
_NOW_NULLABLE = {"theta_deg": sa.Float(), "battery_base": sa.Float(), "battery_computer": sa.Float()}


def upgrade() -> None:
    with op.batch_alter_table("episodes") as batch:
        batch.add_column(sa.Column("original_success", sa.Boolean(), nullable=True))
        batch.add_column(sa.Column("flagged", sa.Boolean(), nullable=False, server_default=sa.false()))
        for name, type_ in _NOW_NULLABLE.items():
            batch.alter_column(name, existing_type=type_, nullable=True)
        batch.alter_column("base_pose", existing_type=sa.JSON(), nullable=True)
    op.create_table(
        "curation_events",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("episode_id", sa.String(length=36), nullable=False),
        sa.Column("action", sa.String(length=16), nullable=False),
        sa.Column("by", sa.String(length=200), nullable=False),
        sa.Column("at", sa.Float(), nullable=False),
        sa.Column("reason", sa.String(length=500), nullable=False),
        sa.Column("success_before", sa.Boolean(), nullable=True),
        sa.Column("success_after", sa.Boolean(), nullable=True),
        sa.PrimaryKeyConstraint("id"),
    )
    op.create_index(op.f("ix_curation_events_episode_id"), "curation_events", ["episode_id"], unique=False)
    # Exports walk episodes in (received_at, episode_id) order, a row group at a time.
    op.create_index("ix_episodes_order", "episodes", ["received_at", "episode_id"], unique=False)
    op.drop_index("ix_episodes_received", table_name="episodes")


def downgrade() -> None:
    """Back to 0004: the curation log and flags go, a relabelled episode keeps its curated label.

    Refused while an episode lacks a field 0004 requires (one imported from a folder export):
    deleting data is not a migration's call.
    """
    missing = (
        op.get_bind()
        .execute(
            sa.text(
                "SELECT count(*) FROM episodes WHERE theta_deg IS NULL OR battery_base IS NULL "
                "OR battery_computer IS NULL OR base_pose IS NULL"
            )
        )
        .scalar_one()
    )
    if missing:
        raise RuntimeError(f"{missing} imported episodes lack fields that revision 0004 requires")
    op.create_index("ix_episodes_received", "episodes", ["received_at"], unique=False)
    op.drop_index("ix_episodes_order", table_name="episodes")
    op.drop_index(op.f("ix_curation_events_episode_id"), table_name="curation_events")
    op.drop_table("curation_events")
    with op.batch_alter_table("episodes") as batch:
        batch.alter_column("base_pose", existing_type=sa.JSON(), nullable=False)
        for name, type_ in _NOW_NULLABLE.items():
            batch.alter_column(name, existing_type=type_, nullable=False)
        batch.drop_column("flagged")
        batch.drop_column("original_success")
