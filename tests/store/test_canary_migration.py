"""Migration 0006 (canaries) on SQLite and PostgreSQL: a store of revision 0005 is upgraded with its
models intact, matches the schema's models exactly, keeps a canary across a reopening, and goes back
only when no model is in canary."""

from __future__ import annotations

import pytest
import sqlalchemy as sa
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy.orm import Session, sessionmaker

from fleet.store import schema_version
from fleet.store.database import open_engine, session_factory
from fleet.store.errors import SchemaOutdated
from fleet.store.schema import Base, Canary, Model


def _store_at_0005(url: str) -> None:
    engine = open_engine(url, create=False)
    with engine.begin() as connection:
        command.upgrade(schema_version._config(connection), "0005")
        connection.execute(
            sa.text(
                "INSERT INTO models (version, created_at, sha256, path, manifest, metrics, episodes_used, "
                "status, note, tainted, taint_note, promotion_seq, promotion_kind) "
                "VALUES ('v1', 5.0, :sha, '/m/v1.json', '{}', '{}', 1, 'promoted', 'first', false, '', 1, "
                "'promote')"
            ),
            {"sha": "b" * 64},
        )
    engine.dispose()


def _migrate(engine: sa.Engine, revision: str) -> None:
    with engine.begin() as connection:
        config = schema_version._config(connection)
        if revision == "head":
            command.upgrade(config, revision)
        else:
            command.downgrade(config, revision)


def _canary(sessions: sessionmaker[Session]) -> None:
    with sessions.begin() as db:
        db.add(
            Model(
                version="v2",
                created_at=6.0,
                sha256="c" * 64,
                path="/m/v2.json",
                manifest={},
                metrics={},
                status="canary",
                promotion_seq=2,
                promotion_kind="canary",
            )
        )
        db.add(
            Canary(
                version="v2",
                base_version="v1",
                robots=["r1", "r3"],
                status="running",
                started_at=7.0,
                min_grasps=60,
                max_grasps=240,
                alpha=0.05,
                reason="",
            )
        )


def test_the_upgrade_keeps_the_models_and_a_canary_survives_a_reopening(store_url: str) -> None:
    _store_at_0005(store_url)
    with pytest.raises(SchemaOutdated):
        open_engine(store_url)
    engine = open_engine(store_url, create=False)
    assert schema_version.upgrade(engine) == ("0005", schema_version.head())
    with engine.connect() as c:
        assert not list(compare_metadata(MigrationContext.configure(c), Base.metadata))
    engine.dispose()
    engine = open_engine(store_url)  # at head: accepted
    _canary(session_factory(engine))
    engine.dispose()
    engine = open_engine(store_url)
    with session_factory(engine)() as db:
        canary = db.get(Canary, "v2")
        assert (canary.robots, canary.looks, canary.figures) == (["r1", "r3"], 0, None)
        assert canary.base_version == "v1"
        assert db.get(Model, "v1").note == "first"
    engine.dispose()


def test_the_downgrade_waits_for_the_canary_to_decide(store_url: str) -> None:
    _store_at_0005(store_url)
    engine = open_engine(store_url, create=False)
    schema_version.upgrade(engine)
    sessions = session_factory(engine)
    _canary(sessions)
    with pytest.raises(RuntimeError, match="1 model"):
        _migrate(engine, "0005")
    with sessions.begin() as db:  # decided: promoted
        db.get(Model, "v2").status = "promoted"
        db.get(Model, "v1").status = "retired"
        db.get(Canary, "v2").status = "promoted"
    _migrate(engine, "0005")
    with engine.connect() as c:
        assert "canaries" not in sa.inspect(c).get_table_names()
        assert c.execute(sa.text("SELECT version, status FROM models ORDER BY version")).all() == [
            ("v1", "retired"),
            ("v2", "promoted"),
        ]
    _migrate(engine, "head")
    with engine.connect() as c:
        assert schema_version.current(c) == schema_version.head()
    engine.dispose()
