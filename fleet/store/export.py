"""From the coordinator's store to the learner's episode records, and plain folder exports.

What may leave the store is decided in one place, fleet/store/selection.py: consent, then flags.

The learner reads a folder: `episodes.jsonl` beside `blobs/<aa>/<sha256>`. The coordinator's blob
store has that layout already, so training from the store only writes the index and reads the
images in place; `export_folder` also copies the images, for a dataset that stands alone.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.blobs import BlobStore
from fleet.store.schema import EpisodeRow
from fleet.store.selection import ORDER, Selection, usable
from learner.data import EpisodeRecord, write_records


def records(
    sessions: sessionmaker[Session],
    *,
    homes: Iterable[str] | None = None,
    robots: Iterable[str] | None = None,
    require_consent: bool = True,
    include_flagged: bool = False,
    batch: int = 5000,
) -> Iterator[EpisodeRecord]:
    """Every usable episode (see `usable`; optionally of some homes or robots only) as a learner
    record, streamed."""
    selection = Selection(
        tuple(homes) if homes is not None else None,
        tuple(robots) if robots is not None else None,
        require_consent,
        include_flagged,
    )
    return _records(sessions, selection, batch)


def _records(
    sessions: sessionmaker[Session], selection: Selection, batch: int = 5000
) -> Iterator[EpisodeRecord]:
    query = select(EpisodeRow).where(usable(sessions, selection)).order_by(*ORDER)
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
                depth_sha256=row.depth_sha256,
            )


def export_folder(
    sessions: sessionmaker[Session],
    blobs: BlobStore,
    out: Path,
    selection: Selection,
    progress: Callable[[int], None] | None = None,
) -> int:
    """Write a self-contained folder export (index and image copies) of `selection`; returns the
    episode count.

    Streamed, so memory does not grow with the store. An interrupted export resumes where it
    stopped: images are copied under a temporary name and renamed, so one already there is
    complete and is not copied again; the index is written aside and renamed at the end, so a
    reader never sees half of one.
    """
    out = Path(out)
    (out / "blobs").mkdir(parents=True, exist_ok=True)

    def copying() -> Iterator[EpisodeRecord]:
        for r in _records(sessions, selection):
            for sha in filter(None, (r.image_sha256, r.depth_sha256)):
                _copy_blob(blobs.path(sha), out / "blobs" / sha[:2] / sha)
            if progress is not None:
                progress(1)
            yield r

    partial = out / ".episodes.jsonl.partial"
    n = write_records(partial, copying())
    os.replace(partial, out / "episodes.jsonl")
    return n


def _copy_blob(source: Path, target: Path) -> None:
    if target.exists():
        return
    target.parent.mkdir(exist_ok=True)
    partial = target.with_name(f".{target.name}.partial")
    shutil.copyfile(source, partial)
    os.replace(partial, target)
