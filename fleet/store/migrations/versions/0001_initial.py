"""The first schema: homes, robots, sessions, episodes, battery readings, models, rejections.

Revision ID: 0001
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None


def upgrade() -> None:
    op.create_table(
        "battery_readings",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("robot_id", sa.String(length=64), nullable=False),
        sa.Column("time", sa.Float(), nullable=False),
        sa.Column("base", sa.Float(), nullable=False),
        sa.Column("computer", sa.Float(), nullable=False),
        sa.Column("state", sa.String(length=32), nullable=False),
        sa.PrimaryKeyConstraint("id"),
    )
    op.create_index("ix_battery_robot_time", "battery_readings", ["robot_id", "time"], unique=False)
    op.create_table(
        "episodes",
        sa.Column("episode_id", sa.String(length=36), nullable=False),
        sa.Column("robot_id", sa.String(length=64), nullable=False),
        sa.Column("home_id", sa.String(length=64), nullable=False),
        sa.Column("session_id", sa.String(length=64), nullable=True),
        sa.Column("model_version", sa.String(length=64), nullable=True),
        sa.Column("time", sa.Float(), nullable=False),
        sa.Column("received_at", sa.Float(), nullable=False),
        sa.Column("image_sha256", sa.String(length=64), nullable=False),
        sa.Column("depth_sha256", sa.String(length=64), nullable=True),
        sa.Column("image_width", sa.Integer(), nullable=False),
        sa.Column("image_height", sa.Integer(), nullable=False),
        sa.Column("u", sa.Float(), nullable=False),
        sa.Column("v", sa.Float(), nullable=False),
        sa.Column("theta_deg", sa.Float(), nullable=False),
        sa.Column("angle_bin", sa.Integer(), nullable=False),
        sa.Column("world_xyz", sa.JSON(), nullable=True),
        sa.Column("success", sa.Boolean(), nullable=False),
        sa.Column("battery_base", sa.Float(), nullable=False),
        sa.Column("battery_computer", sa.Float(), nullable=False),
        sa.Column("base_pose", sa.JSON(), nullable=False),
        sa.Column("ground_truth", sa.JSON(), nullable=True),
        sa.PrimaryKeyConstraint("episode_id"),
    )
    op.create_index("ix_episodes_home", "episodes", ["home_id"], unique=False)
    op.create_index("ix_episodes_received", "episodes", ["received_at"], unique=False)
    op.create_index("ix_episodes_robot", "episodes", ["robot_id"], unique=False)
    op.create_table(
        "homes",
        sa.Column("home_id", sa.String(length=64), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("created_at", sa.Float(), nullable=False),
        sa.Column("notes", sa.String(length=2000), nullable=False),
        sa.Column("hours", sa.JSON(), nullable=True),
        sa.Column("timezone", sa.String(length=64), nullable=False),
        sa.PrimaryKeyConstraint("home_id"),
    )
    op.create_table(
        "models",
        sa.Column("version", sa.String(length=64), nullable=False),
        sa.Column("created_at", sa.Float(), nullable=False),
        sa.Column("sha256", sa.String(length=64), nullable=False),
        sa.Column("path", sa.String(length=1000), nullable=False),
        sa.Column("manifest", sa.JSON(), nullable=False),
        sa.Column("metrics", sa.JSON(), nullable=False),
        sa.Column("episodes_used", sa.Integer(), nullable=False),
        sa.Column("status", sa.String(length=32), nullable=False),
        sa.Column("promoted_at", sa.Float(), nullable=True),
        sa.Column("note", sa.String(length=500), nullable=False),
        sa.PrimaryKeyConstraint("version"),
    )
    op.create_table(
        "rejections",
        sa.Column("reason", sa.String(length=64), nullable=False),
        sa.Column("count", sa.Integer(), nullable=False),
        sa.PrimaryKeyConstraint("reason"),
    )
    op.create_table(
        "robots",
        sa.Column("robot_id", sa.String(length=64), nullable=False),
        sa.Column("home_id", sa.String(length=64), nullable=True),
        sa.Column("online", sa.Boolean(), nullable=False),
        sa.Column("state", sa.String(length=32), nullable=False),
        sa.Column("battery_base", sa.Float(), nullable=True),
        sa.Column("battery_computer", sa.Float(), nullable=True),
        sa.Column("model_version", sa.String(length=64), nullable=True),
        sa.Column("session_id", sa.String(length=64), nullable=True),
        sa.Column("docked", sa.Boolean(), nullable=False),
        sa.Column("pending_episodes", sa.Integer(), nullable=False),
        sa.Column("last_heartbeat", sa.Float(), nullable=True),
        sa.Column("last_seen", sa.Float(), nullable=True),
        sa.Column("first_seen", sa.Float(), nullable=False),
        sa.PrimaryKeyConstraint("robot_id"),
    )
    op.create_table(
        "sessions",
        sa.Column("session_id", sa.String(length=64), nullable=False),
        sa.Column("robot_id", sa.String(length=64), nullable=False),
        sa.Column("home_id", sa.String(length=64), nullable=False),
        sa.Column("status", sa.String(length=32), nullable=False),
        sa.Column("starts_at", sa.Float(), nullable=False),
        sa.Column("ends_at", sa.Float(), nullable=False),
        sa.Column("target_grasps", sa.Integer(), nullable=False),
        sa.Column("end_reason", sa.String(length=64), nullable=True),
        sa.Column("created_at", sa.Float(), nullable=False),
        sa.PrimaryKeyConstraint("session_id"),
    )
    op.create_index(op.f("ix_sessions_home_id"), "sessions", ["home_id"], unique=False)
    op.create_index(op.f("ix_sessions_robot_id"), "sessions", ["robot_id"], unique=False)


def downgrade() -> None:
    op.drop_index(op.f("ix_sessions_robot_id"), table_name="sessions")
    op.drop_index(op.f("ix_sessions_home_id"), table_name="sessions")
    op.drop_table("sessions")
    op.drop_table("robots")
    op.drop_table("rejections")
    op.drop_table("models")
    op.drop_table("homes")
    op.drop_index("ix_episodes_robot", table_name="episodes")
    op.drop_index("ix_episodes_received", table_name="episodes")
    op.drop_index("ix_episodes_home", table_name="episodes")
    op.drop_table("episodes")
    op.drop_index("ix_battery_robot_time", table_name="battery_readings")
    op.drop_table("battery_readings")
