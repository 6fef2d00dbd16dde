"""A deadlock or serialization failure is the database's contention, no episode's fault: the store
runs the transaction again rather than refuse the episode, and what a rolled-back transaction
inserted is inserted again. (The fault is injected: a real deadlock needs two writers to meet at
the right moment, which the ingest test on PostgreSQL once did, losing an episode to it.)"""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import func, select
from sqlalchemy.exc import OperationalError
from support.episodes import make_episode

from fleet.protocol import AckStatus
from fleet.store.blobs import BlobStore
from fleet.store.database import open_engine
from fleet.store.episodes import ATTEMPTS, EpisodeStore
from fleet.store.schema import EpisodeRow, RobotRow


class _Deadlock(Exception):
    sqlstate = "40P01"  # what psycopg's DeadlockDetected carries


def _store_failing(store: EpisodeStore, times: int) -> list[int]:
    """Make the store's next `times` transactions fail with a deadlock after their robot insert."""
    calls = [0]
    ensure = store._ensure_homes_and_robots

    def failing(*args: object) -> tuple[set[str], set[str]]:
        added = ensure(*args)
        calls[0] += 1
        if calls[0] <= times:
            raise OperationalError("INSERT INTO episodes ...", {}, _Deadlock("deadlock detected"))
        return added

    store._ensure_homes_and_robots = failing  # type: ignore[method-assign]
    return calls


def test_a_deadlocked_batch_is_stored_on_a_later_run_robot_rows_and_all(
    store_url: str, tmp_path: Path
) -> None:
    engine = open_engine(store_url)
    store = EpisodeStore(engine, BlobStore(tmp_path / "blobs"))
    calls = _store_failing(store, times=2)
    outcomes = store.store_batch([make_episode("r1", seed=1), make_episode("r2", seed=2)])
    assert [o.status for o in outcomes] == [AckStatus.STORED] * 2 and calls[0] == 3
    with engine.connect() as db:
        assert db.scalar(select(func.count()).select_from(EpisodeRow)) == 2
        # Rolled back twice with the robots' rows: inserted again, not remembered as known.
        assert set(db.scalars(select(RobotRow.robot_id))) == {"r1", "r2"}
    engine.dispose()


def test_a_deadlock_that_persists_raises_and_refuses_no_episode(store_url: str, tmp_path: Path) -> None:
    engine = open_engine(store_url)
    store = EpisodeStore(engine, BlobStore(tmp_path / "blobs"))
    _store_failing(store, times=10 * ATTEMPTS)
    # Raised, so that nothing is acknowledged and the agents send the episodes again later.
    with pytest.raises(OperationalError):
        store.store_batch([make_episode("r1", seed=1), make_episode("r2", seed=2)])
    with engine.connect() as db:
        assert db.scalar(select(func.count()).select_from(EpisodeRow)) == 0
    engine.dispose()
