"""From the coordinator's store to the learner's episode records, and plain folder exports.

The learner reads a folder: `episodes.jsonl` beside `blobs/<aa>/<sha256>`. The coordinator's blob
store has that layout already, so training from the store only writes the index and reads the
images in place; `export_folder` also copies the images, for a dataset that stands alone.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.blobs import BlobStore
from fleet.store.consent import TRAIN, allows
from fleet.store.schema import Episode, Home
from learner.data import EpisodeRecord, write_records


def trainable_homes(sessions: sessionmaker[Session], require_consent: bool = True) -> list[str]:
    """Homes whose episodes may train models and leave the store in exports.

    With `require_consent`: those whose owner's consent covers training now. Without (a lab):
    every home except those whose consent was withdrawn or has expired (a forgotten home's
    consent is withdrawn, so it never comes back either way).
    """
    now = time.time()
    with sessions() as db:
        homes = list(db.scalars(select(Home)))
    if require_consent:
        return [h.home_id for h in homes if allows(h, TRAIN, now)]
    return [
        h.home_id
        for h in homes
        if h.consent_withdrawn_at is None and (h.consent_expires is None or now < h.consent_expires)
    ]


def records(
    sessions: sessionmaker[Session],
    *,
    homes: Iterable[str] | None = None,
    robots: Iterable[str] | None = None,
    require_consent: bool = True,
    batch: int = 5000,
) -> Iterator[EpisodeRecord]:
    """Every stored episode that may be used (see trainable_homes; optionally of some homes or
    robots only) as a learner record, streamed."""
    allowed = set(trainable_homes(sessions, require_consent))
    homes = allowed if homes is None else allowed & set(homes)
    query = select(Episode).order_by(Episode.received_at, Episode.episode_id)
    query = query.where(Episode.home_id.in_(sorted(homes)))
    if robots is not None:
        query = query.where(Episode.robot_id.in_(list(robots)))
    with sessions() as db:
        for row in db.scalars(query.execution_options(yield_per=batch)):
            truth = row.ground_truth or {}
            yield EpisodeRecord(
                episode_id=row.episode_id,
                robot_id=row.robot_id,
                home_id=row.home_id,
                image_sha256=row.image_sha256,
                image_width=row.image_width,
                image_height=row.image_height,
                u=row.u,
                v=row.v,
                angle_bin=row.angle_bin,
                success=row.success,
                time=row.time,
                true_patch=truth.get("patch_index"),
                executed_u=truth.get("executed_u"),
                executed_v=truth.get("executed_v"),
            )


def export_folder(sessions: sessionmaker[Session], blobs: BlobStore, out: Path, **filters: object) -> int:
    """Write a self-contained folder export (index and image copies) of what `records` allows;
    returns the episode count."""
    out = Path(out)
    (out / "blobs").mkdir(parents=True, exist_ok=True)
    rows = list(records(sessions, **filters))
    for r in rows:
        target = out / "blobs" / r.image_sha256[:2] / r.image_sha256
        if not target.exists():
            target.parent.mkdir(exist_ok=True)
            shutil.copyfile(blobs.path(r.image_sha256), target)
    return write_records(out / "episodes.jsonl", rows)
