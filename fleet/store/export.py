"""From the coordinator's store to the learner's episode records, and plain folder exports.

What may leave the store (`usable`): episodes of homes whose consent covers training, never a
flagged one unless asked for (fleet/store/curation.py).

The learner reads a folder: `episodes.jsonl` beside `blobs/<aa>/<sha256>`. The coordinator's blob
store has that layout already, so training from the store only writes the index and reads the
images in place; `export_folder` also copies the images, for a dataset that stands alone.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import ColumnElement, func, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.blobs import BlobStore
from fleet.store.consent import TRAIN, consent_problem
from fleet.store.schema import Episode, Home
from learner.data import EpisodeRecord, write_records


def trainable_homes(sessions: sessionmaker[Session], require_consent: bool = True) -> list[str]:
    """Homes whose episodes may train models and leave the store in exports.

    With `require_consent`: those whose owner's consent covers training now. Without (a lab):
    every home except those whose consent was withdrawn or has expired (a forgotten home's
    consent is withdrawn, so it never comes back either way).
    """
    return [home for home, problem in _judged(sessions, require_consent).items() if problem is None]


def excluded_homes(sessions: sessionmaker[Session], require_consent: bool = True) -> dict[str, str]:
    """The homes `trainable_homes` leaves out, each with why (for a dataset card)."""
    return {home: problem for home, problem in _judged(sessions, require_consent).items() if problem}


def _judged(sessions: sessionmaker[Session], require_consent: bool) -> dict[str, str | None]:
    now = time.time()
    with sessions() as db:
        homes = list(db.scalars(select(Home).order_by(Home.home_id)))
    if require_consent:
        return {h.home_id: consent_problem(h, TRAIN, now) for h in homes}
    return {h.home_id: lab_problem(h, now) for h in homes}


def lab_problem(home: Home, now: float) -> str | None:
    """Why a lab (which keeps no consent records) may still not use a home: its consent was
    withdrawn or has expired."""
    if home.consent_withdrawn_at is not None:
        return f"home {home.home_id} withdrew consent"
    if home.consent_expires is not None and now >= home.consent_expires:
        return f"home {home.home_id}'s consent expired"
    return None


# The order exports stream episodes in: stable, and new episodes come last.
ORDER = (Episode.received_at, Episode.episode_id)


@dataclass(frozen=True)
class Selection:
    """Which stored episodes an export (or a training run) takes."""

    homes: tuple[str, ...] | None = None  # None: every home that consented
    robots: tuple[str, ...] | None = None  # None: every robot
    # Only homes whose owner's consent covers training; False for a lab (see trainable_homes).
    require_consent: bool = True
    # Flagged episodes are left out unless asked for.
    include_flagged: bool = False


def selected_homes(sessions: sessionmaker[Session], selection: Selection) -> list[str]:
    """The homes `selection` takes episodes of: those asked for, of those consent allows."""
    allowed = set(trainable_homes(sessions, selection.require_consent))
    return sorted(allowed if selection.homes is None else allowed & set(selection.homes))


def usable(sessions: sessionmaker[Session], selection: Selection) -> ColumnElement[bool]:
    """The episodes of `selection` that may be used, as a condition on the episodes table: the one
    rule that training, evaluation and every export share (consent, then flags)."""
    condition = Episode.home_id.in_(selected_homes(sessions, selection))
    if selection.robots is not None:
        condition &= Episode.robot_id.in_(list(selection.robots))
    if not selection.include_flagged:
        condition &= Episode.flagged.is_(False)
    return condition


def count(sessions: sessionmaker[Session], selection: Selection) -> int:
    """How many episodes `selection` holds now (for a progress bar)."""
    with sessions() as db:
        return db.scalar(select(func.count()).select_from(Episode).where(usable(sessions, selection)))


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
    query = (
        select(Episode).where(usable(sessions, selection)).order_by(Episode.received_at, Episode.episode_id)
    )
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
            _copy_blob(blobs.path(r.image_sha256), out / "blobs" / r.image_sha256[:2] / r.image_sha256)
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
