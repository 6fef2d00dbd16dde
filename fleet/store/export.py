"""From the coordinator's store to the learner's episode records, and plain folder exports.

The learner reads a folder: `episodes.jsonl` beside `blobs/<aa>/<sha256>`. The coordinator's blob
store has that layout already, so training from the store only writes the index and reads the
images in place; `export_folder` also copies the images, for a dataset that stands alone.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterable, Iterator
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.blobs import BlobStore
from fleet.store.schema import Episode
from learner.data import EpisodeRecord, write_records


def records(sessions: sessionmaker[Session], *, homes: Iterable[str] | None = None, robots: Iterable[str] | None = None, batch: int = 5000) -> Iterator[EpisodeRecord]:
    """Every stored episode (optionally of some homes or robots) as a learner record, streamed."""
    query = select(Episode).order_by(Episode.received_at, Episode.episode_id)
    if homes is not None:
        query = query.where(Episode.home_id.in_(list(homes)))
    if robots is not None:
        query = query.where(Episode.robot_id.in_(list(robots)))
    with sessions() as db:
        for row in db.scalars(query.execution_options(yield_per=batch)):
            truth = row.ground_truth or {}
            yield EpisodeRecord(
                episode_id=row.episode_id, robot_id=row.robot_id, home_id=row.home_id, image_sha256=row.image_sha256,
                image_width=row.image_width, image_height=row.image_height, u=row.u, v=row.v, angle_bin=row.angle_bin,
                success=row.success, time=row.time, true_patch=truth.get("patch_index"), executed_u=truth.get("executed_u"), executed_v=truth.get("executed_v"),
            )


def export_folder(sessions: sessionmaker[Session], blobs: BlobStore, out: Path, **filters: Iterable[str]) -> int:
    """Write a self-contained folder export (index and image copies); returns the episode count."""
    out = Path(out)
    (out / "blobs").mkdir(parents=True, exist_ok=True)
    rows = list(records(sessions, **filters))
    for r in rows:
        target = out / "blobs" / r.image_sha256[:2] / r.image_sha256
        if not target.exists():
            target.parent.mkdir(exist_ok=True)
            shutil.copyfile(blobs.path(r.image_sha256), target)
    return write_records(out / "episodes.jsonl", rows)
