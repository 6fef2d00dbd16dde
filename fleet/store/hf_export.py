"""`fleet export OUT --format hf`: the store as Parquet shards that Hugging Face `datasets` loads.

    datasets.load_dataset("parquet", data_dir=OUT)        # the image column decodes to PIL images
    pyarrow.parquet.read_table(OUT / "data")              # or pyarrow alone: the image is {bytes, path}

One row per grasp episode, every field the store holds (FIELDS), the image as PNG bytes in the
struct that `datasets.Image` reads; the features ride in the Parquet schema's "huggingface"
metadata, so `datasets` needs no script. Layout:

    OUT/README.md                   the dataset card (fleet/store/dataset_card.py)
    OUT/data/train-00000.parquet    shards of `shard_size` episodes, row groups of `row_group_size`
    OUT/.fleet-export.json          the shards complete so far, for resuming

Memory holds one row group: episodes are read from the store a row group at a time, by keyset
(after the last one written, in ORDER), never all at once. A shard is written under a hidden name
and renamed when complete, and only then recorded, so an interrupted export resumes after its
last complete shard; run again on a finished export, it adds the episodes stored since. It starts
over when what the written shards hold may no longer be right: the selection, the homes whose
consent allows them, any curation change, or the count of episodes they cover has moved. The
state file and those checks are the LeRobot export's too (fleet/store/export_state.py).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
from sqlalchemy import ColumnElement, RowMapping
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.blobs import BlobStore
from fleet.store.dataset_card import Provenance, write_card
from fleet.store.errors import ExportError
from fleet.store.export_state import EPISODES, Shard, ShardStats, StateFile, hidden, pages, plan, publish
from fleet.store.selection import Selection, count, excluded_homes, selected_homes, usable

FORMAT = "fleet-hf/1"

# Every column: (datasets feature, as `datasets.Features.from_dict` reads it; what it is).
_F64, _I32, _STR, _BOOL = ({"dtype": t, "_type": "Value"} for t in ("float64", "int32", "string", "bool"))
_F64S = {"feature": _F64, "_type": "List"}
FIELDS: dict[str, tuple[object, str]] = {
    "episode_id": (_STR, "UUID of the grasp attempt (the dedupe key)"),
    "robot_id": (_STR, "the robot that made it"),
    "home_id": (_STR, "the home it was made in"),
    "session_id": (_STR, "the collection session (null: outside one)"),
    "model_version": (_STR, "the model that chose the grasp (null: chosen at random)"),
    "time": (_F64, "the fleet's clock at the grasp, seconds (a simulated clock may run fast)"),
    "received_at": (_F64, "when the store received it, Unix seconds (wall clock)"),
    "image": ({"_type": "Image"}, "the scene, RGB PNG"),
    "image_sha256": (_STR, "sha256 of the image's PNG bytes"),
    "image_width": (_I32, "pixels"),
    "image_height": (_I32, "pixels"),
    "depth": ({"_type": "Image"}, "depth PNG (null where the robot has none)"),
    "depth_sha256": (_STR, "sha256 of the depth PNG"),
    "u": (_F64, "commanded grasp, pixel column"),
    "v": (_F64, "commanded grasp, pixel row"),
    "theta_deg": (_F64, "commanded gripper angle, degrees"),
    "angle_bin": (_I32, "the angle's bin, 0-17 (10 degrees apart, -90 to +80)"),
    "world_xyz": (_F64S, "commanded grasp in the robot's frame, metres (null: unknown)"),
    "success": (_BOOL, "the label: the robot's, or a curator's where relabelled"),
    "original_success": (_BOOL, "the robot's own label where a curator relabelled it (else null)"),
    "flagged": (_BOOL, "flagged by a curator (exported only with --include-flagged)"),
    "battery_base": (_F64, "base battery, 0-1"),
    "battery_computer": (_F64, "computer battery, 0-1"),
    "base_pose": (_F64S, "base pose x, y, yaw"),
    "ground_truth": (
        {"executed_u": _F64, "executed_v": _F64, "patch_index": _I32, "executed_world_xyz": _F64S},
        "simulator only, never a training input: where the grasp really went, and which of the "
        "9 candidate patches that is (null on real robots)",
    ),
}


@dataclass(frozen=True)
class HfExport:
    out: Path
    shards: list[Shard]
    resumed: int  # shards kept from an earlier run
    restarted: str | None  # why the shards of an earlier run were thrown away
    homes: list[str]  # the homes consent allowed

    @property
    def episodes(self) -> int:
        return sum(s.rows for s in self.shards)


@functools.cache
def arrow_schema() -> pa.Schema:
    """The Parquet schema, with `datasets`' features in its metadata (so load_dataset decodes images)."""
    from datasets import Features

    return Features.from_dict({name: feature for name, (feature, _) in FIELDS.items()}).arrow_schema


def export_hf(
    sessions: sessionmaker[Session],
    blobs: BlobStore,
    out: Path,
    selection: Selection,
    *,
    shard_size: int = 5000,
    row_group_size: int = 256,
    progress: Callable[[int], None] | None = None,
) -> HfExport:
    """Write (or resume, or extend) the HF export of `selection` in `out`; returns what is there.

    `progress(n)` is told the episodes of the shards kept from an earlier run first, then each
    row group as it is written.
    """
    out = Path(out)
    (out / "data").mkdir(parents=True, exist_ok=True)
    homes = selected_homes(sessions, selection)
    state = StateFile(out, plan(FORMAT, sessions, selection, homes), Shard)
    condition = usable(sessions, selection, in_order=True)
    shards, restarted = _resumable(sessions, state, condition)
    state.save(shards)  # marks the folder as ours before the first shard is published
    resumed = len(shards)
    if progress is not None and shards:
        progress(sum(s.rows for s in shards))
    after = shards[-1].last if shards else None
    rows = pages(sessions, condition, after, row_group_size)
    for shard in _write_shards(out, rows, blobs, len(shards), shard_size, progress):
        shards.append(shard)
        state.save(shards)
    state.save(shards)
    write_card(out, FIELDS, shards, provenance(sessions, selection, homes))
    return HfExport(out, shards, resumed, restarted, homes)


def provenance(sessions: sessionmaker[Session], selection: Selection, homes: list[str]) -> Provenance:
    """What decided which episodes an export of `selection` holds (for its dataset card)."""
    flagged = replace(selection, include_flagged=True)
    return Provenance(
        require_consent=selection.require_consent,
        include_flagged=selection.include_flagged,
        homes=homes,
        excluded=excluded_homes(sessions, selection.require_consent),
        flagged_left_out=0
        if selection.include_flagged
        else count(sessions, flagged) - count(sessions, selection),
    )


def _resumable(
    sessions: sessionmaker[Session], state: StateFile[Shard], condition: ColumnElement[bool]
) -> tuple[list[Shard], str | None]:
    """The complete shards of an earlier run that are still right, and why none are if so (then
    removed)."""
    out = state.out
    if not state.path.exists() and any((out / "data").glob("*.parquet")):
        raise ExportError(f"{out / 'data'} holds Parquet files of something else: choose an empty folder")
    shards, why = state.kept(sessions, condition)
    if why is not None:
        for f in (out / "data").glob("*.parquet"):
            f.unlink()
        state.path.unlink()
    return shards, why


def _write_shards(
    out: Path,
    pages: Iterator[list[RowMapping]],
    blobs: BlobStore,
    first: int,
    shard_size: int,
    progress: Callable[[int], None] | None,
) -> Iterator[Shard]:
    """Shards `first`, `first + 1`, ... from `pages`, each yielded once complete on disk."""
    index, writer, stats = first, None, ShardStats()
    pending: list[RowMapping] = []
    try:
        for page in pages:
            pending.extend(page)
            while pending:
                take, pending = pending[: shard_size - stats.rows], pending[shard_size - stats.rows :]
                if writer is None:
                    writer = pq.ParquetWriter(hidden(out / _name(index)), arrow_schema())
                writer.write_table(
                    pa.Table.from_pylist([_row(r, blobs) for r in take], schema=arrow_schema())
                )
                stats.add(take)
                if progress is not None:
                    progress(len(take))
                if stats.rows == shard_size:
                    yield _finish(out, index, writer, stats)
                    index, writer, stats = index + 1, None, ShardStats()
        if writer is not None:
            yield _finish(out, index, writer, stats)
            writer = None
    finally:
        if writer is not None:  # interrupted: the hidden partial file stays until the next run
            writer.close()


def _finish(out: Path, index: int, writer: pq.ParquetWriter, stats: ShardStats) -> Shard:
    writer.close()
    name = _name(index)
    publish(out / name)
    return stats.shard(name)


def _name(index: int) -> str:
    return f"data/train-{index:05d}.parquet"


def _row(r: Mapping, blobs: BlobStore) -> dict:
    truth = r["ground_truth"]
    return {
        **{name: r[name] for name in FIELDS if name in EPISODES.c and name != "ground_truth"},
        "image": {"bytes": image_bytes(blobs, r["image_sha256"], r["episode_id"]), "path": None},
        "depth": (
            {"bytes": image_bytes(blobs, r["depth_sha256"], r["episode_id"]), "path": None}
            if r["depth_sha256"]
            else None
        ),
        "ground_truth": {k: truth.get(k) for k in FIELDS["ground_truth"][0]} if truth else None,
    }


def image_bytes(blobs: BlobStore, sha256: str, episode_id: str) -> bytes:
    """An episode's image from the blob store; an ExportError names the episode if it is missing."""
    try:
        return blobs.get(sha256)
    except FileNotFoundError:
        raise ExportError(
            f"episode {episode_id}: image {sha256[:12]} is missing from the blob store"
        ) from None
