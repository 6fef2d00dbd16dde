"""`fleet import FOLDER`: another store's export merged into this one.

    fleet export shared/ --format hf --data-dir site-a     # at one site
    fleet import shared/ --data-dir site-b                 # at another: twice is the same as once

It reads either export Fleet writes: a folder export (`episodes.jsonl` beside `blobs/`, the
learner's records: what it does not carry, such as batteries and the exact angle, stays unknown
here) or an HF export (`data/*.parquet`, every field). Episodes dedupe by id and images by their
sha256 (an image whose bytes do not match its hash is refused as corrupt). The receiving store's
consent rules apply, as at ingest: with `require_consent`, an episode is stored only if its home
is registered here and its owner's consent covers collection now; without (a lab), any home
except one whose consent was withdrawn or has expired, and unknown homes are registered. What is
refused is counted by home, with the reason. Each batch is one transaction under the write lock
that orders ingest against forgetting (database.lock_for_writing), images on disk before the rows.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import pyarrow.parquet as pq
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.blobs import BlobStore
from fleet.store.consent import COLLECT, consent_problem
from fleet.store.curation import FLAG, RELABEL
from fleet.store.database import insert_ignoring_existing, lock_for_writing
from fleet.store.errors import ImportSourceError
from fleet.store.hf_export import FIELDS
from fleet.store.schema import CurationEvent, EpisodeRow, Home, RobotRow
from fleet.store.selection import lab_problem

if TYPE_CHECKING:
    from learner.data import EpisodeRecord

FOLDER, HF = "folder", "hf"
# The episodes table's columns an HF export carries (all of them; ground truth apart, a struct there).
EPISODE_COLUMNS = tuple(name for name in FIELDS if name in EpisodeRow.__table__.c and name != "ground_truth")


@dataclass
class Incoming:
    """One episode to import: its row for the episodes table, and its images' bytes (None: missing)."""

    row: dict
    image: bytes | None
    depth: bytes | None = None


@dataclass
class ImportReport:
    source: str  # FOLDER or HF
    stored: int = 0
    duplicates: int = 0
    corrupt: int = 0  # image missing, or not the bytes its hash names
    refused: Counter[str] = field(default_factory=Counter)  # home -> episodes refused
    reasons: dict[str, str] = field(default_factory=dict)  # home -> why

    @property
    def seen(self) -> int:
        return self.stored + self.duplicates + self.corrupt + sum(self.refused.values())


def detect(folder: Path) -> str:
    """Which kind of Fleet export `folder` holds."""
    folder = Path(folder)
    if _shards(folder):
        return HF
    if (folder / "episodes.jsonl").exists():
        return FOLDER
    raise ImportSourceError(f"{folder} holds no Fleet export (episodes.jsonl, or data/*.parquet)")


def size(folder: Path) -> int:
    """How many episodes the export holds (for a progress bar), without reading them."""
    if detect(folder) == HF:
        return sum(pq.ParquetFile(f).metadata.num_rows for f in _shards(folder))
    with open(Path(folder) / "episodes.jsonl") as f:
        return sum(1 for line in f if line.strip())


def import_export(
    sessions: sessionmaker[Session],
    blobs: BlobStore,
    folder: Path,
    *,
    by: str,
    require_consent: bool = True,
    batch: int = 256,
    progress: Callable[[int], None] | None = None,
) -> ImportReport:
    """Merge the export in `folder` into the store; `by` (who runs it) goes on curation records
    of episodes that arrive flagged or relabelled."""
    source = detect(folder)
    report = ImportReport(source)
    read = _read_hf if source == HF else _read_folder
    for items in read(Path(folder), batch):
        _store(sessions, blobs, items, report, require_consent, by, f"imported from {folder}")
        if progress is not None:
            progress(len(items))
    return report


def _shards(folder: Path) -> list[Path]:
    return sorted(p for p in (Path(folder) / "data").glob("*.parquet") if not p.name.startswith("."))


def _read_hf(folder: Path, batch: int) -> Iterator[list[Incoming]]:
    columns = set(EPISODE_COLUMNS) | {"image", "depth"}
    for path in _shards(folder):
        shard = pq.ParquetFile(path)
        if missing := columns - set(shard.schema_arrow.names):
            raise ImportSourceError(f"{path} is not a Fleet HF export: no {', '.join(sorted(missing))}")
        for record_batch in shard.iter_batches(batch_size=batch):
            yield [_from_hf(r) for r in record_batch.to_pylist()]


def _from_hf(r: dict) -> Incoming:
    truth = r["ground_truth"]
    row = {name: r[name] for name in EPISODE_COLUMNS} | {
        "ground_truth": dict(truth) if truth is not None else None
    }
    image, depth = (r[k]["bytes"] if r[k] is not None else None for k in ("image", "depth"))
    return Incoming(row, image, depth)


def _read_folder(folder: Path, batch: int) -> Iterator[list[Incoming]]:
    from learner.data import EpisodeRecord  # the folder format; it loads torch: only here

    now = time.time()
    items: list[Incoming] = []
    with open(folder / "episodes.jsonl") as f:
        for line in f:
            if line.strip():
                items.append(_from_record(EpisodeRecord(**json.loads(line)), folder / "blobs", now))
            if len(items) == batch:
                yield items
                items = []
    if items:
        yield items


def _from_record(r: EpisodeRecord, blob_root: Path, now: float) -> Incoming:
    """A learner record as a row: what it does not carry stays null; it was received now."""
    image = blob_root / r.image_sha256[:2] / r.image_sha256
    truth = (
        {"executed_u": r.executed_u, "executed_v": r.executed_v, "patch_index": r.true_patch}
        if r.true_patch is not None
        else None
    )
    row = dict.fromkeys(EPISODE_COLUMNS) | {
        "episode_id": r.episode_id,
        "robot_id": r.robot_id,
        "home_id": r.home_id,
        "time": r.time,
        "received_at": now,
        "image_sha256": r.image_sha256,
        "depth_sha256": r.depth_sha256,
        "image_width": r.image_width,
        "image_height": r.image_height,
        "u": r.u,
        "v": r.v,
        "angle_bin": r.angle_bin,
        "success": r.success,
        "flagged": False,
        "ground_truth": truth,
    }
    depth = blob_root / r.depth_sha256[:2] / r.depth_sha256 if r.depth_sha256 else None
    return Incoming(
        row,
        image.read_bytes() if image.exists() else None,
        depth.read_bytes() if depth is not None and depth.exists() else None,
    )


def _store(
    sessions: sessionmaker[Session],
    blobs: BlobStore,
    items: list[Incoming],
    report: ImportReport,
    require_consent: bool,
    by: str,
    note: str,
) -> None:
    sound = [i for i in items if _intact(i)]
    report.corrupt += len(items) - len(sound)
    with sessions.begin() as db:
        lock_for_writing(db, exclusive=False)
        ids = [i.row["episode_id"] for i in sound]
        known = set(db.scalars(select(EpisodeRow.episode_id).where(EpisodeRow.episode_id.in_(ids))))
        refused = _refusals(db, {i.row["home_id"] for i in sound}, require_consent)
        new: dict[str, Incoming] = {}
        for item in sound:
            episode_id, home_id = item.row["episode_id"], item.row["home_id"]
            if episode_id in known or episode_id in new:
                report.duplicates += 1
            elif home_id in refused:
                report.refused[home_id] += 1
                report.reasons[home_id] = refused[home_id]
            else:
                new[episode_id] = item
        if not new:
            return
        fresh = list(new.values())
        blobs.put_many([i.image for i in fresh] + [i.depth for i in fresh if i.depth is not None])
        _register(db, fresh)
        insert_ignoring_existing(db, EpisodeRow.__table__, [i.row for i in fresh], "episode_id")
        db.add_all(_curation_records(fresh, by, note))
        report.stored += len(fresh)


def _intact(item: Incoming) -> bool:
    """Its images are there and are the bytes their hashes name."""
    if item.image is None or BlobStore.hash_of(item.image) != item.row["image_sha256"]:
        return False
    if item.row.get("depth_sha256") is None:
        return True
    return item.depth is not None and BlobStore.hash_of(item.depth) == item.row["depth_sha256"]


def _refusals(db: Session, home_ids: set[str], require_consent: bool) -> dict[str, str]:
    """The homes whose episodes this store may not take, with why (the home rows locked shared,
    as at ingest, so a forget cannot run in between)."""
    query = select(Home).where(Home.home_id.in_(home_ids)).with_for_update(read=True)
    homes = {h.home_id: h for h in db.scalars(query)}
    now = time.time()
    problems = {}
    for home_id in home_ids:
        home = homes.get(home_id)
        if require_consent:
            problem = consent_problem(home, COLLECT, now)
            if home is None:
                problem = f"home {home_id} is not registered here (fleet homes add, or fleet apply)"
        else:
            problem = lab_problem(home, now) if home is not None else None
        if problem:
            problems[home_id] = problem
    return problems


def _register(db: Session, items: list[Incoming]) -> None:
    """Homes (a lab's) and robots this store has not seen, as ingest registers them."""
    now = time.time()
    homes = {i.row["home_id"] for i in items}
    insert_ignoring_existing(
        db,
        Home.__table__,
        [{"home_id": h, "name": h, "created_at": now, "notes": ""} for h in homes],
        "home_id",
    )
    robots = {i.row["robot_id"]: i.row["home_id"] for i in items}
    rows = [{"robot_id": r, "home_id": h, "first_seen": now} for r, h in robots.items()]
    insert_ignoring_existing(db, RobotRow.__table__, rows, "robot_id")


def _curation_records(items: list[Incoming], by: str, note: str) -> list[CurationEvent]:
    """Episodes that arrive flagged or relabelled get a record here too: the exporting store's
    log does not travel, so it says who imported them, and from where."""
    now = time.time()
    events = []
    for r in (i.row for i in items):
        common = {"episode_id": r["episode_id"], "by": by, "at": now}
        if r["flagged"]:
            events.append(CurationEvent(action=FLAG, reason=f"{note}, flagged there", **common))
        if r["original_success"] is not None:
            events.append(
                CurationEvent(
                    action=RELABEL,
                    reason=f"{note}, relabelled there",
                    success_before=r["original_success"],
                    success_after=r["success"],
                    **common,
                )
            )
    return events
