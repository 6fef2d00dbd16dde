"""Migration 0005 (curation) on SQLite and PostgreSQL: a store of revision 0004 is upgraded with its
episodes intact, curates and imports afterwards, matches the models exactly, and goes back."""

from __future__ import annotations

from pathlib import Path

import pytest
import sqlalchemy as sa
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from support.episodes import make_episode

from fleet.store import curation, schema_version
from fleet.store.blobs import BlobStore
from fleet.store.database import open_engine, session_factory
from fleet.store.episodes import EpisodeStore
from fleet.store.errors import SchemaOutdated
from fleet.store.schema import Base, EpisodeRow


def _store_at_0004(url: str) -> None:
    engine = open_engine(url, create=False)
    with engine.begin() as connection:
        command.upgrade(schema_version._config(connection), "0004")
        connection.execute(
            sa.text(
                "INSERT INTO episodes (episode_id, robot_id, home_id, time, "
                "received_at, image_sha256, image_width, image_height, u, v, theta_deg, "
                "angle_bin, success, battery_base, battery_computer, base_pose) "
                "VALUES ('e1', 'r1', 'h1', 3.0, 4.0, :sha, 64, 64, "
                "10.0, 20.0, 5.0, 9, false, 0.5, 0.6, '[0, 0, 0]')"
            ),
            {"sha": "a" * 64},
        )
    engine.dispose()


def _migrate(engine: sa.Engine, revision: str) -> None:
    with engine.begin() as connection:
        config = schema_version._config(connection)
        if revision == "head":
            command.upgrade(config, revision)
        else:
            command.downgrade(config, revision)


def test_curation_survives_the_upgrade_and_the_schema_matches_the_models(
    store_url: str, tmp_path: Path
) -> None:
    _store_at_0004(store_url)
    with pytest.raises(SchemaOutdated):
        open_engine(store_url)
    engine = open_engine(store_url, create=False)
    assert schema_version.upgrade(engine) == ("0004", schema_version.head())
    with engine.connect() as c:
        assert not list(compare_metadata(MigrationContext.configure(c), Base.metadata))
    engine.dispose()
    engine = open_engine(store_url)  # at head now: accepted
    sessions = session_factory(engine)
    with sessions() as db:
        old = db.get(EpisodeRow, "e1")
        assert (old.flagged, old.original_success, old.theta_deg, old.success) == (False, None, 5.0, False)
    curation.relabel(sessions, "e1", True, by="ana", reason="held")
    curation.flag(sessions, ["e1"], by="ana", reason="blurred")
    # Ingest after the upgrade: new episodes are unflagged without saying so.
    blobs = BlobStore(tmp_path / "blobs")
    fresh = make_episode()
    EpisodeStore(engine, blobs).store_batch([fresh])
    with sessions() as db:
        assert db.get(EpisodeRow, fresh.episode_id).flagged is False
    engine.dispose()

    engine = open_engine(store_url)
    reopened = session_factory(engine)
    with reopened() as db:
        e1 = db.get(EpisodeRow, "e1")
        assert (e1.success, e1.original_success, e1.flagged) == (True, False, True)
    assert [(e.action, e.reason) for e in curation.history(reopened, "e1")] == [
        ("relabel", "held"),
        ("flag", "blurred"),
    ]
    engine.dispose()
    blobs.close()


def test_the_downgrade_keeps_curated_labels_and_refuses_to_drop_imported_episodes(store_url: str) -> None:
    _store_at_0004(store_url)
    engine = open_engine(store_url, create=False)
    schema_version.upgrade(engine)
    sessions = session_factory(engine)
    curation.relabel(sessions, "e1", True, by="ana", reason="held")
    with sessions.begin() as db:  # an episode imported from a folder export: no batteries, no angle
        db.add(
            EpisodeRow(
                episode_id="e2",
                robot_id="r1",
                home_id="h1",
                time=1.0,
                received_at=2.0,
                image_sha256="b" * 64,
                image_width=64,
                image_height=64,
                u=1.0,
                v=2.0,
                angle_bin=3,
                success=True,
            )
        )
    # One revision at a time, as an operator would: pysqlite emits no BEGIN before DDL, so on
    # SQLite a later revision's refusal cannot undo an earlier one's dropped table.
    _migrate(engine, "0005")
    with pytest.raises(RuntimeError, match="1 imported episodes"):
        _migrate(engine, "0004")
    with sessions.begin() as db:
        db.delete(db.get(EpisodeRow, "e2"))
    _migrate(engine, "0004")
    with engine.connect() as c:
        assert c.execute(sa.text("SELECT episode_id, success FROM episodes")).all() == [("e1", True)]
        assert "curation_events" not in sa.inspect(c).get_table_names()
    _migrate(engine, "head")
    with engine.connect() as c:
        assert schema_version.current(c) == schema_version.head()
    engine.dispose()
