"""Collecting orphan blobs: image files that no episode names.

An ingest writes its images before its transaction commits; if the process dies in between, the
files stay and no row names them. Such a file may hold a home's camera image that is never used,
and a forget would not find it. Hourly, the coordinator deletes every blob file older than an
hour (no ingest still running could be about to name it) that no episode names, deciding under the
write lock against ingest (database.lock_for_writing), so that an ingest taking up the same
content at that moment is ordered before or after, never between.
"""

from __future__ import annotations

import time

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.blobs import BlobStore
from fleet.store.database import lock_for_writing
from fleet.store.schema import EpisodeRow

CHUNK = 500


def collect_orphan_blobs(
    sessions: sessionmaker[Session],
    blobs: BlobStore,
    *,
    older_than_s: float = 3600.0,
    now: float | None = None,
) -> int:
    """Delete the blob files older than `older_than_s` that no episode names; return how many."""
    now = time.time() if now is None else now
    candidates = [sha for sha, mtime in blobs.files() if mtime < now - older_than_s]
    deleted = 0
    for i in range(0, len(candidates), CHUNK):
        chunk = candidates[i : i + CHUNK]
        with sessions.begin() as db:
            lock_for_writing(db, exclusive=True)
            named = set(db.scalars(select(EpisodeRow.image_sha256).where(EpisodeRow.image_sha256.in_(chunk))))
            named |= set(
                db.scalars(select(EpisodeRow.depth_sha256).where(EpisodeRow.depth_sha256.in_(chunk)))
            )
            for sha in chunk:
                if sha not in named and blobs.delete(sha):
                    deleted += 1
    return deleted
