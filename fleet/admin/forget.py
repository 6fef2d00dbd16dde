"""Forgetting a home, and retention: its episodes, their images and derived data really go.

`forget_home` withdraws the home's consent and deletes, in one transaction, its episodes and
collection sessions, records what happened (who, when, how much), and marks every model trained
on the home's data as tainted, so that it is never promoted again and the next model is trained
without it. The image files no remaining episode names are removed from disk before the commit,
while the transaction holds the write lock against ingest (database.lock_for_writing): images are
shared by content hash, and no other home's episode can take up one of them in between, nor can an
episode of the home slip in. (Should the commit then fail, only the forgotten home's images are
gone; running the forget again finishes it.)
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass

from sqlalchemy import ColumnElement, delete, or_, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.admin.errors import AdminError
from fleet.store.blobs import BlobStore
from fleet.store.database import lock_for_writing
from fleet.store.schema import CollectionSession, CurationEvent, EpisodeRow, ForgetRecord, Home, Model


@dataclass(frozen=True)
class Deleted:
    episodes: int
    blobs: int
    bytes: int
    models_tainted: tuple[str, ...]


def forget_home(
    sessions: sessionmaker[Session], blobs: BlobStore, home_id: str, by: str, note: str = ""
) -> Deleted:
    now = time.time()
    with sessions.begin() as db:
        lock_for_writing(db, exclusive=True)
        home = db.get(Home, home_id, with_for_update=True)
        if home is None:
            raise AdminError(f"no home {home_id!r}")
        home.consent_withdrawn_at = home.consent_withdrawn_at or now
        doomed = _delete_episodes(db, EpisodeRow.home_id == home_id)
        db.execute(delete(CollectionSession).where(CollectionSession.home_id == home_id))
        tainted = _taint_models(
            db, home_id, f"trained on home {home_id}, forgotten {time.strftime('%Y-%m-%d', time.gmtime(now))}"
        )
        orphans = _unreferenced(db, doomed)
        size = sum(_size(blobs, sha) for sha in orphans)
        db.add(
            ForgetRecord(
                home_id=home_id,
                reason="forget",
                requested_by=by,
                at=now,
                episodes_deleted=doomed.count,
                blobs_deleted=len(orphans),
                bytes_deleted=size,
                models_tainted=list(tainted),
                note=note,
            )
        )
        for sha in orphans:
            blobs.delete(sha)
    return Deleted(doomed.count, len(orphans), size, tuple(tainted))


def apply_retention(
    sessions: sessionmaker[Session], blobs: BlobStore, now: float | None = None
) -> dict[str, Deleted]:
    """Delete, per home with a retention period, the episodes received longer ago than it."""
    now = time.time() if now is None else now
    done: dict[str, Deleted] = {}
    with sessions() as db:
        homes = [
            (h.home_id, h.retention_days)
            for h in db.scalars(select(Home).where(Home.retention_days.is_not(None)))
        ]
    for home_id, days in homes:
        with sessions.begin() as db:
            lock_for_writing(db, exclusive=True)
            db.get(Home, home_id, with_for_update=True)
            cutoff = now - days * 86400
            doomed = _delete_episodes(db, (EpisodeRow.home_id == home_id) & (EpisodeRow.received_at < cutoff))
            if not doomed.count:
                continue
            orphans = _unreferenced(db, doomed)
            size = sum(_size(blobs, sha) for sha in orphans)
            db.add(
                ForgetRecord(
                    home_id=home_id,
                    reason="retention",
                    requested_by="retention",
                    at=now,
                    episodes_deleted=doomed.count,
                    blobs_deleted=len(orphans),
                    bytes_deleted=size,
                    models_tainted=[],
                    note=f"older than {days:g} days",
                )
            )
            for sha in orphans:
                blobs.delete(sha)
        done[home_id] = Deleted(doomed.count, len(orphans), size, ())
    return done


@dataclass(frozen=True)
class _Doomed:
    count: int
    shas: frozenset[str]


def _delete_episodes(db: Session, condition: ColumnElement[bool]) -> _Doomed:
    rows = db.execute(select(EpisodeRow.image_sha256, EpisodeRow.depth_sha256).where(condition)).all()
    shas = frozenset(s for row in rows for s in row if s)
    # Curators' notes on these episodes go with them.
    db.execute(
        delete(CurationEvent).where(
            CurationEvent.episode_id.in_(select(EpisodeRow.episode_id).where(condition))
        )
    )
    db.execute(delete(EpisodeRow).where(condition))
    return _Doomed(len(rows), shas)


def _unreferenced(db: Session, doomed: _Doomed) -> list[str]:
    """The images of the deleted episodes that no remaining episode names (content-addressed)."""
    if not doomed.shas:
        return []
    shas = sorted(doomed.shas)
    still = set()
    for i in range(0, len(shas), 500):
        chunk = shas[i : i + 500]
        still |= set(db.scalars(select(EpisodeRow.image_sha256).where(EpisodeRow.image_sha256.in_(chunk))))
        still |= set(db.scalars(select(EpisodeRow.depth_sha256).where(EpisodeRow.depth_sha256.in_(chunk))))
    return [s for s in shas if s not in still]


def _taint_models(db: Session, home_id: str, note: str) -> list[str]:
    tainted = []
    for model in db.scalars(select(Model).where(or_(Model.tainted.is_(False), Model.tainted.is_(None)))):
        if home_id in (model.manifest.get("dataset", {}).get("homes") or []):
            model.tainted = True
            model.taint_note = note[:500]
            tainted.append(model.version)
    return tainted


def _size(blobs: BlobStore, sha: str) -> int:
    try:
        return blobs.path(sha).stat().st_size
    except FileNotFoundError:
        return 0


def tainted_current(sessions: sessionmaker[Session]) -> Model | None:
    """The promoted model, if it was trained on a forgotten home (the operator must be warned)."""
    with sessions() as db:
        return db.scalars(select(Model).where(Model.status == "promoted", Model.tainted.is_(True))).first()


def history(sessions: sessionmaker[Session], home_ids: Iterable[str] | None = None) -> list[ForgetRecord]:
    with sessions() as db:
        query = select(ForgetRecord).order_by(ForgetRecord.at)
        if home_ids is not None:
            query = query.where(ForgetRecord.home_id.in_(list(home_ids)))
        return list(db.scalars(query))
