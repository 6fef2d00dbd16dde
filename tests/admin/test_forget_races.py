"""Forgetting a home while episodes arrive: the moment between an ingest putting its images and
committing its rows. Images are shared by content hash, so a forget that ran in that moment once
deleted an image another home's new episode used, and (on SQLite) let an episode of the home
being forgotten in after the forget. The ingest now holds the write lock from its start.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session, sessionmaker
from support.episodes import make_episode, new_id

from fleet.admin import roster
from fleet.admin.forget import forget_home
from fleet.coordinator.model_registry import ModelRegistry
from fleet.protocol import AckStatus, Refusal
from fleet.store.blobs import BlobStore
from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.store.episodes import EpisodeStore, Outcome
from fleet.store.orphans import collect_orphan_blobs
from fleet.store.schema import EpisodeRow
from learner.config import ModelConfig
from learner.networks import RobustGrasp
from learner.weights import save


class ForgetAfterPut(BlobStore):
    """The real blob store, which, once its images are put and before the ingest commits, runs
    `during` on another thread and gives it two seconds to finish: the moment a forget once
    slipped into."""

    def __init__(self, root: Path, during: Callable[[], object]) -> None:
        super().__init__(root)
        self.during: Callable[[], object] | None = during
        self.thread: threading.Thread | None = None

    def put_many(self, blobs: Sequence[bytes]) -> list[str]:
        digests = super().put_many(blobs)
        if self.during is not None:
            self.thread, self.during = threading.Thread(target=self.during), None
            self.thread.start()
            self.thread.join(timeout=2.0)
        return digests


def _fleet(url: str) -> tuple[Engine, sessionmaker[Session]]:
    engine = open_engine(url)
    sessions = session_factory(engine)
    roster.apply(sessions, roster.simulated_fleet({"ra": "home-a", "rb": "home-b"}))
    return engine, sessions


def test_forgetting_a_home_never_deletes_an_image_another_homes_new_episode_uses(
    tmp_path: Path, store_url: str
) -> None:
    engine, sessions = _fleet(store_url)
    plain = BlobStore(tmp_path / "blobs")
    first = make_episode("ra", home_id="home-a", seed=1)
    stored = Outcome(AckStatus.STORED)
    assert EpisodeStore(engine, plain, require_consent=True).store_batch([first]) == [stored]
    racing = ForgetAfterPut(tmp_path / "blobs", lambda: forget_home(sessions, plain, "home-a", by="test"))
    same_image = make_episode("rb", home_id="home-b", seed=1, episode_id=new_id())
    assert EpisodeStore(engine, racing, require_consent=True).store_batch([same_image]) == [stored]
    racing.thread.join(timeout=30)
    with sessions() as db:
        [sha] = db.scalars(select(EpisodeRow.image_sha256).where(EpisodeRow.home_id == "home-b"))
        assert (
            db.scalar(select(func.count()).select_from(EpisodeRow).where(EpisodeRow.home_id == "home-a")) == 0
        )
    assert plain.has(sha), "home-b's stored episode must keep its image"
    engine.dispose()


def test_no_episode_of_a_home_slips_in_while_it_is_forgotten(tmp_path: Path, store_url: str) -> None:
    engine, sessions = _fleet(store_url)
    plain = BlobStore(tmp_path / "blobs")
    racing = ForgetAfterPut(tmp_path / "blobs", lambda: forget_home(sessions, plain, "home-b", by="test"))
    EpisodeStore(engine, racing, require_consent=True).store_batch(
        [make_episode("rb", home_id="home-b", seed=2)]
    )
    racing.thread.join(timeout=30)
    with sessions() as db:
        left = db.scalar(select(func.count()).select_from(EpisodeRow).where(EpisodeRow.home_id == "home-b"))
    assert left == 0, "an episode committed around the forget must be forgotten too"
    # And after the forget, the home's episodes are refused.
    [verdict] = EpisodeStore(engine, plain, require_consent=True).store_batch(
        [make_episode("rb", home_id="home-b", seed=3)]
    )
    assert verdict.refusal is Refusal.NO_CONSENT and "withdrew consent" in verdict.reason
    engine.dispose()


def test_a_model_trained_on_a_home_forgotten_before_it_registered_is_tainted(tmp_path: Path) -> None:
    """A training that started before the forget registers after it: it must not be promoted."""
    engine, sessions = _fleet(sqlite_url(tmp_path / "fleet.db"))
    forget_home(sessions, BlobStore(tmp_path / "blobs"), "home-a", by="test")
    beats_a_constant = {
        "heldout_logloss": 0.55,
        "heldout_base_logloss": 0.62,
        "heldout_auc": 0.74,
        "heldout_auc_lo": 0.70,
        "heldout_auc_hi": 0.78,
        # Above the untrained network its training started from, too (fleet/coordinator/model_registry.py).
        "untrained_heldout_auc": 0.5,
        "heldout_auc_vs_untrained": 0.24,
        "heldout_auc_vs_untrained_lo": 0.19,
        "heldout_n": 400.0,
    }
    late = save(
        RobustGrasp(ModelConfig(robot_ids=["ra", "rb"])),
        tmp_path / "models",
        "v1",
        dataset={"homes": ["home-a", "home-b"]},
        metrics=beats_a_constant,
    )
    clean = save(
        RobustGrasp(ModelConfig(robot_ids=["rb"])),
        tmp_path / "models",
        "v2",
        dataset={"homes": ["home-b"]},
        metrics=beats_a_constant,
    )
    models = ModelRegistry(sessions)
    assert models.register(late).tainted and not models.register(clean).tainted
    verdict = models.judge("v1", margin=0.0)
    assert not verdict.promoted and "home-a" in verdict.reason
    assert models.judge("v2", margin=0.0).promoted
    engine.dispose()


def test_orphan_blobs_left_by_an_interrupted_ingest_are_collected(tmp_path: Path) -> None:
    """Blobs are written before the transaction that names them: a crash in between leaves files
    no episode names. Old ones are deleted; named ones and fresh ones (an ingest may be running) stay."""
    engine, sessions = _fleet(sqlite_url(tmp_path / "fleet.db"))
    blobs = BlobStore(tmp_path / "blobs")
    EpisodeStore(engine, blobs, require_consent=True).store_batch(
        [make_episode("ra", home_id="home-a", seed=1)]
    )
    [named] = [sha for sha, _ in blobs.files()]
    old_orphan, fresh_orphan = (
        blobs.put(b"an image whose row never committed"),
        blobs.put(b"one being ingested now"),
    )
    hour_ago = time.time() - 7200
    for sha in (named, old_orphan):
        os.utime(blobs.path(sha), (hour_ago, hour_ago))
    assert collect_orphan_blobs(sessions, blobs) == 1
    assert blobs.has(named) and blobs.has(fresh_orphan) and not blobs.has(old_orphan)
    engine.dispose()
