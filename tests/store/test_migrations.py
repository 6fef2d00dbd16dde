"""Alembic migrations on SQLite and PostgreSQL: an existing store is upgraded with its data intact."""

from __future__ import annotations

import subprocess
import sys

import pytest
import sqlalchemy as sa
from alembic import command

from fleet.store import schema_version
from fleet.store.database import open_engine
from fleet.store.errors import SchemaOutdated


def _store_at_first_revision(url: str, versioned: bool) -> None:
    """A store as the first Fleet release left it, with data in it."""
    engine = open_engine(url, create=False)
    with engine.begin() as connection:
        command.upgrade(schema_version._config(connection), schema_version.FIRST)
        connection.execute(
            sa.text(
                "INSERT INTO homes (home_id, name, created_at, notes, timezone) "
                "VALUES ('h1', 'Flat 1', 1.0, '', 'UTC')"
            )
        )
        connection.execute(
            sa.text(
                "INSERT INTO robots (robot_id, home_id, online, state, docked, pending_episodes, first_seen) "
                "VALUES ('r1', 'h1', false, 'idle', false, 0, 2.0)"
            )
        )
        connection.execute(
            sa.text(
                "INSERT INTO episodes (episode_id, robot_id, home_id, time, received_at, "
                "image_sha256, image_width, image_height, u, v, theta_deg, angle_bin, success, "
                "battery_base, battery_computer, base_pose) "
                "VALUES ('e1', 'r1', 'h1', 3.0, 4.0, :sha, 64, 64, 10.0, 20.0, 0.0, 9, true, "
                "0.5, 0.6, '[0, 0, 0]')"
            ),
            {"sha": "a" * 64},
        )
        connection.execute(
            sa.text(
                "INSERT INTO models "
                "(version, created_at, sha256, path, manifest, metrics, episodes_used, status, note) "
                "VALUES ('v1', 5.0, :sha, '/m/v1.json', '{}', '{}', 1, 'promoted', '')"
            ),
            {"sha": "b" * 64},
        )
        if not versioned:  # made before migrations existed: no alembic_version table at all
            connection.execute(sa.text("DROP TABLE alembic_version"))
    engine.dispose()


@pytest.mark.parametrize("versioned", [True, False], ids=["stamped", "pre-migrations"])
def test_upgrade_keeps_the_data_and_adds_the_new_schema(store_url: str, versioned: bool) -> None:
    _store_at_first_revision(store_url, versioned)
    with pytest.raises(SchemaOutdated, match="fleet db upgrade"):
        open_engine(store_url)
    out = subprocess.run(
        [sys.executable, "-m", "fleet", "db", "upgrade", "--db", store_url],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert f"0001 -> {schema_version.head()}" in out
    engine = open_engine(store_url)  # at head now: accepted
    with engine.connect() as c:
        assert c.execute(sa.text("SELECT home_id, name FROM homes")).all() == [("h1", "Flat 1")]
        assert c.execute(sa.text("SELECT episode_id, robot_id, u, v, success FROM episodes")).all() == [
            ("e1", "r1", 10.0, 20.0, True)
        ]
        assert c.execute(sa.text("SELECT version, status, signature FROM models")).all() == [
            ("v1", "promoted", None)
        ]
        assert "leases" in sa.inspect(c).get_table_names()
    engine.dispose()
    again = subprocess.run(
        [sys.executable, "-m", "fleet", "db", "upgrade", "--db", store_url],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "already at" in again


def test_a_fresh_store_is_created_at_the_newest_revision(store_url: str) -> None:
    engine = open_engine(store_url)
    with engine.connect() as c:
        assert schema_version.current(c) == schema_version.head()
    engine.dispose()
