"""`fleet export OUT --format lerobot`: the store as a LeRobotDataset, format v3.0 (lerobot 0.6).

    LeRobotDataset("fleet/grasps", root=OUT)       # lerobot 0.6, Python >= 3.12: docs/lerobot.md
    pyarrow.parquet.read_table(OUT / "data")        # or pyarrow alone: the image is {bytes, path}

Each grasp episode is a LeRobot episode of one frame: `observation.image` (the scene, the PNG the
store holds), `action` (the grasp pixel u, v and the gripper angle in degrees, float32),
`next.success` (the label), LeRobot's `timestamp`, `frame_index`, `episode_index`, `index` and
`task_index`, and the fleet's own columns (FLEET, CURATION). The files, as lerobot's own writer lays
them out (read from lerobot 0.6.1's datasets/ package, and checked against a dataset it wrote), but
for one episodes file to each data file:

    OUT/data/chunk-000/file-000.parquet            frames; the next file once one passes
                                                   `file_size_mb`, the next chunk after `chunks_size`
    OUT/meta/episodes/chunk-000/file-000.parquet   one row per episode of the data file of the same
                                                   chunk and file: its file, frames, stats
    OUT/meta/tasks.parquet                         the one task (TASK)
    OUT/meta/stats.json                            each feature's min, max, mean, std, count, quantiles
    OUT/meta/info.json                             features, fps, counts, path templates: written last,
                                                   so an interrupted export does not load
    OUT/README.md                                  the dataset card (fleet/store/dataset_card.py)
    OUT/.fleet-export.json                         the parts complete so far, for resuming

Memory holds one row group: the store is paged as the HF export pages it (fleet/store/hf_export.py),
and the stats need only a histogram each. The export is written in parts: a data file and the
episodes file of the same chunk and file index, begun together and ended together once the data
file passes `file_size_mb` (lerobot reads every episodes file and finds each episode's frames by
its `data/` indices, so it does not mind one episodes file per data file). A part is written under
hidden names, renamed when complete, and only then recorded in the state file, with its episodes'
count, the last one's ORDER key, what it holds (for the card) and its images' summed histogram
(for meta/stats.json's image stats, without decoding them again): fleet/store/export_state.py,
which the HF export shares. LeRobot's indices number the whole dataset, in ORDER, new episodes
last; so an interrupted export resumes after its last complete part, numbering on from the
episodes the kept parts hold, and run again on a finished export it adds the episodes stored
since, in parts of their own. It starts over, and says why, when the selection, the homes whose
consent allows them, any curation change, the image shape, `file_size_mb` or `chunks_size`, or
the count of episodes the kept parts cover has changed. meta/info.json is removed when a run
begins and written last, so an interrupted export never loads as complete; meta/stats.json (read
back from the data files' numeric columns, and the parts' histograms), the task and the card are
written again at the end of every run.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from sqlalchemy import ColumnElement, RowMapping, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.blobs import BlobStore
from fleet.store.dataset_card import Layout, write_card
from fleet.store.errors import ExportError
from fleet.store.export_state import (
    EPISODES,
    STATE,
    Shard,
    ShardStats,
    StateFile,
    hidden,
    pages,
    plan,
    publish,
    write_whole,
)
from fleet.store.hf_export import image_bytes, provenance
from fleet.store.selection import Selection, selected_homes, trainable_homes, usable

# Also marks OUT as a LeRobot export of ours (of any version), which a new one may resume or replace.
FORMAT = "fleet-lerobot/2"
CODEBASE_VERSION = "v3.0"
# An episode is one frame, so no frame period exists; 1 keeps timestamp = frame_index / fps.
FPS = 1
TASK = "grasp an object"
IMAGE = "observation.image"
# lerobot's defaults (DEFAULT_CHUNK_SIZE, DEFAULT_DATA_FILE_SIZE_IN_MB): files per chunk folder, and
# the size past which its writer begins a new file.
CHUNKS_SIZE, FILE_SIZE_MB = 1000, 100
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}  # lerobot's
BINS = 5000  # per dimension of a numeric feature, for its quantiles (lerobot's RunningQuantileStats)

# The fleet's own columns beside LeRobot's: strings, empty where the store has null (torch's default
# collate refuses None, so a DataLoader could not batch them).
FLEET = {
    "episode_id": "UUID of the grasp attempt (the store's dedupe key)",
    "robot_id": "the robot that made it",
    "home_id": "the home it was made in",
    "session_id": "the collection session (empty: outside one)",
    "model_version": "the model that chose the grasp (empty: chosen at random)",
}
# Curation, as the HF export shows it, but never null (for the same reason).
CURATION = {
    "robot_success": "the robot's own label (`next.success` is a curator's where relabelled)",
    "flagged": "flagged by a curator (exported only with --include-flagged)",
}
WHAT = {
    IMAGE: "the scene, RGB PNG as the robot sent it",
    "action": "the commanded grasp: pixel column u, pixel row v, gripper angle in degrees",
    "next.success": "the label: the robot's, or a curator's where relabelled",
    **FLEET,
    **CURATION,
    "timestamp": "seconds into the episode: 0 (an episode is one frame)",
    "frame_index": "the frame in its episode: 0",
    "episode_index": "the episode, numbered in the order the store received them",
    "index": "the frame in the whole dataset (= episode_index)",
    "task_index": f"0, the one task: {TASK!r}",
}
LEROBOT = Layout(
    header="""---
pretty_name: Fleet grasp episodes
tags: [LeRobot, robotics, grasping]
task_categories: [robotics]
configs:
- config_name: default
  data_files: data/*/*.parquet
---
""",
    files="LeRobotDataset v3.0 data files under `data/`",
    usage=(
        "from lerobot.datasets.lerobot_dataset import LeRobotDataset   # lerobot 0.6, Python >= 3.12",
        'ds = LeRobotDataset("fleet/grasps", root="THIS_FOLDER")   # observation.image: (3, H, W) floats',
        "import pyarrow.parquet as pq",
        'table = pq.read_table("THIS_FOLDER/data")   # or pyarrow alone: observation.image = {bytes, path}',
    ),
    labels="`next.success` is the curator's label, `robot_success` the robot's",
)
# The Arrow type of an episode's min and max of a feature, as lerobot writes them (float32 as double).
_EXTREME_TYPES = {"bool": pa.bool_(), "int64": pa.int64(), "float32": pa.float64()}
_LEVELS = np.arange(256)


# Why an earlier run's parts are thrown away when these settings changed (beside export_state's).
RESTART = {
    "shape": "the images are not of the size the earlier export declared",
    "file_size_mb": "the earlier export's data files were rolled at another size",
    "chunks_size": "the earlier export put another number of files in each chunk",
}


@dataclass(frozen=True)
class Part(Shard):
    """A complete part, as the state file records it: `file` its data file, `episodes` the
    episodes file of the same chunk and file index."""

    KIND: ClassVar[str] = "part"

    episodes: str
    pixels: list[list[int]]  # (3, 256): its images' histogram of each RGB channel, summed

    def files(self) -> tuple[str, ...]:
        return (self.file, self.episodes)


@dataclass(frozen=True)
class LeRobotExport:
    out: Path
    files: list[Part]  # the parts (data files), with what each holds
    resumed: int  # parts kept from an earlier run
    restarted: str | None  # why the parts of an earlier run were thrown away
    homes: list[str]  # the homes consent allowed

    @property
    def episodes(self) -> int:
        return sum(p.rows for p in self.files)


def features(height: int, width: int) -> dict[str, dict]:
    """The dataset's features, as meta/info.json holds them, for images of `height` x `width`."""

    def value(dtype: str, shape: int = 1, names: list[str] | None = None) -> dict:
        return {"dtype": dtype, "shape": [shape], "names": names}

    return {
        IMAGE: {"dtype": "image", "shape": [height, width, 3], "names": ["height", "width", "channels"]},
        "action": value("float32", 3, ["u", "v", "theta_deg"]),
        "next.success": value("bool"),
        **{name: value("string") for name in FLEET},
        **{name: value("bool") for name in CURATION},
        "timestamp": value("float32"),
        **{name: value("int64") for name in ("frame_index", "episode_index", "index", "task_index")},
    }


def export_lerobot(
    sessions: sessionmaker[Session],
    blobs: BlobStore,
    out: Path,
    selection: Selection,
    *,
    row_group_size: int = 256,
    file_size_mb: int = FILE_SIZE_MB,
    chunks_size: int = CHUNKS_SIZE,
    progress: Callable[[int], None] | None = None,
) -> LeRobotExport:
    """Write (or resume, or extend) the LeRobotDataset of `selection` in `out`; returns what is there.

    `progress(n)` is told the episodes of the parts kept from an earlier run first, then each row
    group as it is written.
    """
    out = Path(out)
    _refuse_others(out)
    homes = selected_homes(sessions, selection)
    condition = usable(sessions, selection, in_order=True)
    shape = _image_shape(sessions, condition)  # before anything is touched: a refusal keeps the export
    settings = {"shape": shape, "file_size_mb": file_size_mb, "chunks_size": chunks_size}
    state = StateFile(out, plan(FORMAT, sessions, selection, homes, **settings), Part)
    if shape is None:
        _refuse_empty(sessions, state, selection)
    (out / "meta/info.json").unlink(missing_ok=True)
    parts, restarted = _resumable(sessions, state, condition)
    out.mkdir(parents=True, exist_ok=True)
    state.save(parts)  # marks the folder as ours before the first part is begun
    resumed, total = len(parts), sum(p.rows for p in parts)
    if progress is not None and parts:
        progress(total)
    feats = features(*shape)
    rows = pages(sessions, condition, parts[-1].last if parts else None, row_group_size)
    first = (len(parts), total)
    for part in _write_parts(out, rows, blobs, feats, first, file_size_mb * 1024**2, chunks_size, progress):
        parts.append(part)
        state.save(parts)
    _finish(out, feats, parts)
    write_card(
        out,
        {name: (_type(ft), WHAT[name]) for name, ft in feats.items()},
        parts,
        provenance(sessions, selection, homes),
        LEROBOT,
    )
    _write_json(out / "meta/info.json", _info(feats, sum(p.rows for p in parts), file_size_mb, chunks_size))
    return LeRobotExport(out, parts, resumed, restarted, homes)


def _refuse_others(out: Path) -> None:
    """Refuse a folder that is neither empty nor a LeRobot export of ours."""
    if not out.exists() or not any(out.iterdir()):
        return
    state = out / STATE
    if not state.exists() or not json.loads(state.read_text()).get("format", "").startswith("fleet-lerobot/"):
        raise ExportError(f"{out} holds something else: choose an empty folder")


def _resumable(
    sessions: sessionmaker[Session], state: StateFile[Part], condition: ColumnElement[bool]
) -> tuple[list[Part], str | None]:
    """The complete parts of an earlier run that are still right, and why none are if so (the
    earlier export then removed); any file no kept part holds is removed too (a part renamed but
    not yet recorded, or half written), so that lerobot never reads it."""
    parts, why = state.kept(sessions, condition, RESTART)
    if why is not None:
        for name in ("data", "meta"):
            shutil.rmtree(state.out / name, ignore_errors=True)
        state.path.unlink()
    kept = {state.out / f for p in parts for f in p.files()}
    for folder in ("data", "meta/episodes"):
        for path in (state.out / folder).glob("*/*"):
            if path not in kept:
                path.unlink()
    return parts, why


def _refuse_empty(sessions: sessionmaker[Session], state: StateFile[Part], selection: Selection) -> None:
    """Refuse an export of no episodes. What an earlier run exported here is left as it was (a
    selection mistyped must not cost it), unless it holds a home whose episodes may no longer leave
    the store: then it goes, and the folder stays marked as ours for the next run."""
    allowed = set(trainable_homes(sessions, selection.require_consent))
    gone = sorted(set(state.earlier_homes()) - allowed)
    if not gone:
        raise ExportError(
            "no episodes to export: a LeRobotDataset needs one at least "
            f"(what was exported in {state.out} before is left as it was)"
        )
    for name in ("data", "meta"):
        shutil.rmtree(state.out / name, ignore_errors=True)
    (state.out / "README.md").unlink(missing_ok=True)
    state.save([])
    raise ExportError(
        f"no episodes to export; the earlier export in {state.out} was removed: the episodes of "
        f"{', '.join(gone)} may no longer leave the store"
    )


def _image_shape(sessions: sessionmaker[Session], condition: ColumnElement[bool]) -> list[int] | None:
    """[height, width] of every selected image (a LeRobotDataset declares one shape per camera);
    None when there are none."""
    query = select(EPISODES.c.image_height, EPISODES.c.image_width).where(condition).distinct().limit(2)
    with sessions() as db:
        sizes = db.execute(query).all()
    if len(sizes) > 1:
        (h1, w1), (h2, w2) = sizes
        raise ExportError(
            f"the images are of more than one size ({w1}x{h1}, {w2}x{h2}): a LeRobotDataset has one "
            "image shape; export the homes of each size apart (--home)"
        )
    return [sizes[0][0], sizes[0][1]] if sizes else None


def _write_parts(
    out: Path,
    rows: Iterator[list[RowMapping]],
    blobs: BlobStore,
    feats: dict[str, dict],
    first: tuple[int, int],
    limit: int,
    chunks_size: int,
    progress: Callable[[int], None] | None,
) -> Iterator[Part]:
    """Parts `first` (its number, and the index of its first episode), then the next, ... of the
    episodes in `rows`, each yielded once complete on disk. Part k is chunk k // `chunks_size`, file
    k % `chunks_size`, as lerobot's writer numbers its files; it ends once its data file has passed
    `limit` bytes."""
    number, index = first
    schemas = (_data_schema(feats), _episodes_schema(feats))
    part = None
    try:
        for page in rows:
            if part is None:
                part = _Part(out, divmod(number, chunks_size), schemas)
            part.write(page, blobs, feats, index)
            index += len(page)
            if progress is not None:
                progress(len(page))
            if part.size() >= limit:
                yield part.finish()
                part, number = None, number + 1
        if part is not None:
            yield part.finish()
            part = None
    finally:
        if part is not None:  # interrupted: its hidden files stay until the next run removes them
            part.close()


class _Part:
    """A part being written: its data and episodes files under hidden names, a row group of each per
    page, and what they hold so far."""

    def __init__(self, out: Path, where: tuple[int, int], schemas: tuple[pa.Schema, pa.Schema]) -> None:
        self.chunk, self.file = where
        self.names = tuple(
            t.format(chunk_index=self.chunk, file_index=self.file) for t in (DATA_PATH, EPISODES_PATH)
        )
        self.paths = tuple(out / name for name in self.names)
        self.writers: list[pq.ParquetWriter] = []
        for path, schema in zip(self.paths, schemas, strict=True):
            path.parent.mkdir(parents=True, exist_ok=True)
            self.writers.append(pq.ParquetWriter(hidden(path), schema))
        self.stats = ShardStats()
        self.pixels = np.zeros((3, 256), np.int64)

    def write(self, page: list[RowMapping], blobs: BlobStore, feats: dict[str, dict], index: int) -> None:
        frames, episodes = [], []
        for i, r in enumerate(page, index):
            frame, histogram = _frame(r, blobs, i, feats[IMAGE]["shape"])
            episodes.append(_episode(frame, histogram, feats, self.chunk, self.file))
            frames.append(frame)
            self.pixels += histogram
        for writer, rows in zip(self.writers, (frames, episodes), strict=True):
            writer.write_table(pa.Table.from_pylist(rows, schema=writer.schema))
        self.stats.add(page)

    def size(self) -> int:
        """Bytes of its data file so far."""
        return hidden(self.paths[0]).stat().st_size

    def finish(self) -> Part:
        self.close()
        for path in self.paths:
            publish(path)
        data, episodes = self.names
        return Part(**vars(self.stats.shard(data)), episodes=episodes, pixels=self.pixels.tolist())

    def close(self) -> None:
        for writer in self.writers:
            writer.close()


def _finish(out: Path, feats: dict[str, dict], parts: list[Part]) -> None:
    """What the whole dataset holds, once all parts are there: the task and the stats (the
    numeric features' read back from the data files, the images' from the parts' histograms)."""
    _write_tasks(out)
    files = [out / p.file for p in parts]
    stats = {name: _feature_stats(files, name, ft["dtype"]) for name, ft in feats.items() if _numeric(ft)}
    pixels = np.sum([p.pixels for p in parts], axis=0)
    _write_json(out / "meta/stats.json", {**stats, IMAGE: _pixel_stats(pixels, sum(p.rows for p in parts))})


def _frame(r: RowMapping, blobs: BlobStore, index: int, shape: list[int]) -> tuple[dict, np.ndarray]:
    """A data row of the episode, and its image's pixel histogram (which also checks its shape)."""
    png = image_bytes(blobs, r["image_sha256"], r["episode_id"])
    frame = {
        IMAGE: {"bytes": png, "path": None},
        "action": [
            float(np.float32(r[name])) for name in ("u", "v", "theta_deg")
        ],  # float32, as the file holds it
        "next.success": bool(r["success"]),
        **{name: r[name] or "" for name in FLEET},
        "robot_success": bool(r["success"] if r["original_success"] is None else r["original_success"]),
        "flagged": bool(r["flagged"]),
        "timestamp": 0.0,
        "frame_index": 0,
        "episode_index": index,
        "index": index,
        "task_index": 0,
    }
    return frame, _histogram(png, shape, r["episode_id"])


def _histogram(png: bytes, shape: list[int], episode_id: str) -> np.ndarray:
    """Counts of each level 0-255 in each RGB channel: (3, 256)."""
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.dtype != np.uint8 or list(image.shape) != shape:
        h, w, _ = shape
        raise ExportError(
            f"episode {episode_id}: its image is not the {w}x{h} 8-bit RGB the dataset declares"
        )
    return np.stack([np.bincount(image[..., c].ravel(), minlength=256) for c in (2, 1, 0)])  # BGR


def _episode(frame: dict, histogram: np.ndarray, feats: dict[str, dict], chunk: int, file: int) -> dict:
    """The episode's row of meta/episodes, as lerobot's writer fills it: where its frame is (the data
    file of the same chunk and file as this episodes file), and each feature's stats over its one
    frame."""
    index = frame["index"]
    stats = {}
    for name, ft in feats.items():
        if ft["dtype"] == "image":
            stats.update(_prefixed(name, _pixel_stats(histogram, 1)))
        elif _numeric(ft):
            stats.update(_prefixed(name, _frame_stats(frame[name])))
    return {
        "episode_index": index,
        "tasks": [TASK],
        "length": 1,
        "data/chunk_index": chunk,
        "data/file_index": file,
        "dataset_from_index": index,
        "dataset_to_index": index + 1,
        **stats,
        "meta/episodes/chunk_index": chunk,
        "meta/episodes/file_index": file,
    }


def _prefixed(name: str, stats: dict[str, list]) -> dict[str, list]:
    return {f"stats/{name}/{stat}": value for stat, value in stats.items()}


def _frame_stats(value: object) -> dict[str, list]:
    """A feature's stats over one frame (as lerobot computes them: every quantile is the value)."""
    values = value if isinstance(value, list) else [value]
    floats = [float(v) for v in values]
    return {"min": values, "max": values, "mean": floats, "std": [0.0] * len(values), "count": [1]} | {
        q: floats for q in QUANTILES
    }


def _pixel_stats(histogram: np.ndarray, frames: int) -> dict[str, list]:
    """Per-channel stats of pixels in [0, 1] from their (3, 256) histogram, shaped (3, 1, 1) as
    lerobot keeps an image's; exact, quantiles included (lerobot's own sample and estimate them)."""
    n = histogram.sum(axis=1)
    mean = histogram @ _LEVELS / n
    seen = histogram > 0
    # A quantile's level: the first whose cumulative count reaches p n (numpy's "inverted_cdf").
    targets = np.outer(n, list(QUANTILES.values()))  # (3, quantiles)
    quantiles = (histogram.cumsum(axis=1)[:, None, :] < targets[:, :, None]).sum(axis=2)
    stats = np.vstack(
        [
            seen.argmax(axis=1),
            255 - seen[:, ::-1].argmax(axis=1),
            mean,
            np.sqrt(np.maximum(histogram @ _LEVELS**2 / n - mean**2, 0.0)),
            quantiles.T,
        ]
    )
    shaped = (stats / 255).reshape(len(stats), 3, 1, 1).tolist()
    return dict(zip(("min", "max", "mean", "std", *QUANTILES), shaped, strict=True)) | {"count": [frames]}


def _feature_stats(files: list[Path], name: str, dtype: str) -> dict[str, list]:
    """A numeric feature's stats over the whole dataset, read back from the data files in two passes
    (memory: a batch of the column and a histogram): moments and range, then a histogram of that
    range for the quantiles, to within half of (max - min) / BINS. lerobot averages the quantiles of
    its episodes instead, which for episodes of one frame gives every quantile the mean."""
    count, total, squares, low, high = 0, 0.0, 0.0, np.inf, -np.inf
    for x in _columns(files, name):
        count, total, squares = count + len(x), total + x.sum(0), squares + (x**2).sum(0)
        low, high = np.minimum(low, x.min(0)), np.maximum(high, x.max(0))
    histograms = np.zeros((len(low), BINS))
    for x in _columns(files, name):
        for d in range(len(low)):
            histograms[d] += np.histogram(x[:, d], bins=BINS, range=(low[d], high[d]))[0]
    mean = total / count
    return {
        "min": _typed(low, dtype),
        "max": _typed(high, dtype),
        "mean": mean.tolist(),
        "std": np.sqrt(np.maximum(squares / count - mean**2, 0.0)).tolist(),
        "count": [count],
    } | {q: _quantiles(histograms, low, high, p * count) for q, p in QUANTILES.items()}


def _columns(files: list[Path], name: str) -> Iterator[np.ndarray]:
    """The column `name` of the data files, in batches, as float64 (rows, dims)."""
    for path in files:
        for batch in pq.ParquetFile(path).iter_batches(columns=[name]):
            column = batch.column(0)
            if pa.types.is_fixed_size_list(column.type):
                yield column.flatten().to_numpy().astype(np.float64).reshape(len(column), -1)
            else:
                yield column.to_numpy(zero_copy_only=False).astype(np.float64)[:, None]


def _typed(values: np.ndarray, dtype: str) -> list:
    """Min or max in the feature's own type, as lerobot's stats.json holds them."""
    kind = {"bool": bool, "int64": int}.get(dtype, float)
    return [kind(v) for v in values]


def _quantiles(histograms: np.ndarray, low: np.ndarray, high: np.ndarray, target: float) -> list[float]:
    """In each dimension, the middle of the bin where the cumulative count reaches `target`."""
    bins = [min(int(np.searchsorted(h.cumsum(), target)), BINS - 1) for h in histograms]
    return [float(lo + (b + 0.5) * (hi - lo) / BINS) for b, lo, hi in zip(bins, low, high, strict=True)]


def _numeric(ft: dict) -> bool:
    return ft["dtype"] not in ("image", "string")


def _type(ft: dict) -> str:
    """A feature's type for the dataset card."""
    if ft["dtype"] == "image":
        h, w, c = ft["shape"]
        return f"image, {h}x{w}x{c} (PNG; `{{bytes, path}}`)"
    shape = ft["shape"][0]
    return ft["dtype"] if shape == 1 else f"{ft['dtype']}[{shape}] ({', '.join(ft['names'])})"


def _hf_feature(ft: dict) -> dict:
    """The `datasets` feature lerobot reads a feature as (its get_hf_features_from_features)."""
    if ft["dtype"] == "image":
        return {"_type": "Image"}
    value = {"_type": "Value", "dtype": ft["dtype"]}
    return value if ft["shape"] == [1] else {"_type": "List", "feature": value, "length": ft["shape"][0]}


def _data_schema(feats: dict[str, dict]) -> pa.Schema:
    """The data files' schema, with `datasets`' features in its metadata, as lerobot writes them
    (so `datasets.load_dataset("parquet", ...)` decodes the images too)."""
    from datasets import Features

    return Features.from_dict({name: _hf_feature(ft) for name, ft in feats.items()}).arrow_schema


def _episodes_schema(feats: dict[str, dict]) -> pa.Schema:
    index = [
        (name, pa.int64())
        for name in ("data/chunk_index", "data/file_index", "dataset_from_index", "dataset_to_index")
    ]
    stats = []
    for name, ft in feats.items():
        if ft["dtype"] == "image":
            values = extremes = pa.list_(pa.list_(pa.list_(pa.float64())))
        elif _numeric(ft):
            values, extremes = pa.list_(pa.float64()), pa.list_(_EXTREME_TYPES[ft["dtype"]])
        else:
            continue
        types = {
            "min": extremes,
            "max": extremes,
            "mean": values,
            "std": values,
            "count": pa.list_(pa.int64()),
        }
        stats += [
            (f"stats/{name}/{stat}", kind)
            for stat, kind in (types | dict.fromkeys(QUANTILES, values)).items()
        ]
    return pa.schema(
        [
            ("episode_index", pa.int64()),
            ("tasks", pa.list_(pa.string())),
            ("length", pa.int64()),
            *index,
            *stats,
            ("meta/episodes/chunk_index", pa.int64()),
            ("meta/episodes/file_index", pa.int64()),
        ]
    )


def _write_tasks(out: Path) -> None:
    """meta/tasks.parquet as lerobot writes it: pandas' with the task as its index (lerobot names a
    frame's task `tasks.iloc[task_index].name`), the types fixed (pandas 3 would write large_string)."""
    import pandas as pd

    tasks = pd.DataFrame({"task_index": [0]}, index=pd.Index([TASK], name="task"))
    schema = pa.schema([("task_index", pa.int64()), ("task", pa.string())])
    pq.write_table(pa.Table.from_pandas(tasks, schema=schema), out / "meta/tasks.parquet")


def _info(feats: dict[str, dict], episodes: int, file_size_mb: int, chunks_size: int) -> dict:
    return {
        "codebase_version": CODEBASE_VERSION,
        "fps": FPS,
        "features": feats,
        "total_episodes": episodes,
        "total_frames": episodes,
        "total_tasks": 1,
        "chunks_size": chunks_size,
        "data_files_size_in_mb": file_size_mb,
        "video_files_size_in_mb": 200,  # lerobot's default; there are no videos
        "data_path": DATA_PATH,
        "video_path": None,
        "robot_type": None,  # a fleet mixes robots: each frame's is in robot_id
        "splits": {"train": f"0:{episodes}"},
    }


def _write_json(path: Path, value: dict) -> None:
    write_whole(path, json.dumps(value, indent=4))
