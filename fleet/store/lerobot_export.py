"""`fleet export OUT --format lerobot`: the store as a LeRobotDataset, format v3.0 (lerobot 0.6).

    LeRobotDataset("fleet/grasps", root=OUT)       # lerobot 0.6, Python >= 3.12: docs/lerobot.md
    pyarrow.parquet.read_table(OUT / "data")        # or pyarrow alone: the image is {bytes, path}

Each grasp episode is a LeRobot episode of one frame: `observation.image` (the scene, the PNG the
store holds), `action` (the grasp pixel u, v and the gripper angle in degrees, float32),
`next.success` (the label), LeRobot's `timestamp`, `frame_index`, `episode_index`, `index` and
`task_index`, and the fleet's own columns (FLEET, CURATION). The files, as lerobot's own writer lays them
out (read from lerobot 0.6.1's datasets/ package, and checked against a dataset it wrote):

    OUT/data/chunk-000/file-000.parquet            frames; the next file once one passes
                                                   `file_size_mb`, the next chunk after `chunks_size`
    OUT/meta/episodes/chunk-000/file-000.parquet   one row per episode: its file, frames, stats
    OUT/meta/tasks.parquet                         the one task (TASK)
    OUT/meta/stats.json                            each feature's min, max, mean, std, count, quantiles
    OUT/meta/info.json                             features, fps, counts, path templates: written last,
                                                   so an interrupted export does not load
    OUT/README.md                                  the dataset card (fleet/store/dataset_card.py)

Memory holds one row group: the store is paged as the HF export pages it (fleet/store/hf_export.py),
and the stats need only a histogram each. LeRobot's indices number the whole dataset, so an export
is written whole each time: run again, it replaces the LeRobot export it wrote in OUT before.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from sqlalchemy import ColumnElement, RowMapping, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.blobs import BlobStore
from fleet.store.dataset_card import Layout, write_card
from fleet.store.errors import ExportError
from fleet.store.hf_export import EPISODES, Shard, ShardStats, image_bytes, pages, provenance
from fleet.store.selection import Selection, selected_homes, usable

FORMAT = "fleet-lerobot/1"
STATE = ".fleet-export.json"  # marks OUT as a LeRobot export of ours, which a new one may replace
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


@dataclass(frozen=True)
class LeRobotExport:
    out: Path
    episodes: int
    files: list[Shard]  # the data files, with what each holds
    homes: list[str]  # the homes consent allowed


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
    """Write the LeRobotDataset of `selection` in `out` (replacing one written there before).

    `progress(n)` is told each row group as it is written.
    """
    out = Path(out)
    _clear(out)
    homes = selected_homes(sessions, selection)
    condition = usable(sessions, selection, in_order=True)
    feats = features(*_image_shape(sessions, condition))
    data = _Files(out, DATA_PATH, _data_schema(feats), file_size_mb, chunks_size)
    meta = _Files(out, EPISODES_PATH, _episodes_schema(feats), file_size_mb, chunks_size)
    with data, meta:
        rows = pages(sessions, condition, None, row_group_size)
        total, pixels, files = _write_episodes(rows, blobs, feats, data, meta, progress)
    _write_tasks(out)
    stats = {
        name: _feature_stats(data.paths, name, ft["dtype"]) for name, ft in feats.items() if _numeric(ft)
    }
    _write_json(out / "meta/stats.json", {**stats, IMAGE: _pixel_stats(pixels, total)})
    card = {name: (_type(ft), WHAT[name]) for name, ft in feats.items()}
    write_card(out, card, files, provenance(sessions, selection, homes), LEROBOT)
    _write_json(out / "meta/info.json", _info(feats, total, file_size_mb, chunks_size))
    return LeRobotExport(out, total, files, homes)


def _clear(out: Path) -> None:
    """Make `out` ready for an export: empty, or holding a LeRobot export of ours (then removed)."""
    state = out / STATE
    if out.exists() and any(out.iterdir()):
        if not state.exists() or json.loads(state.read_text()).get("format") != FORMAT:
            raise ExportError(f"{out} holds something else: choose an empty folder")
        for name in ("data", "meta"):
            shutil.rmtree(out / name, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    state.write_text(json.dumps({"format": FORMAT}))


def _image_shape(sessions: sessionmaker[Session], condition: ColumnElement[bool]) -> tuple[int, int]:
    """(height, width) of every selected image: a LeRobotDataset declares one shape per camera."""
    query = select(EPISODES.c.image_height, EPISODES.c.image_width).where(condition).distinct().limit(2)
    with sessions() as db:
        sizes = db.execute(query).all()
    if not sizes:
        raise ExportError("no episodes to export: a LeRobotDataset needs one at least")
    if len(sizes) > 1:
        (h1, w1), (h2, w2) = sizes
        raise ExportError(
            f"the images are of more than one size ({w1}x{h1}, {w2}x{h2}): a LeRobotDataset has one "
            "image shape; export the homes of each size apart (--home)"
        )
    return sizes[0][0], sizes[0][1]


def _write_episodes(
    rows: Iterator[list[RowMapping]],
    blobs: BlobStore,
    feats: dict[str, dict],
    data: _Files,
    meta: _Files,
    progress: Callable[[int], None] | None,
) -> tuple[int, np.ndarray, list[Shard]]:
    """Each page of `rows` as a row group of data and of episodes; returns how many were written,
    their pixel histogram and what each data file holds."""
    index, pixels, files = 0, np.zeros((3, 256), np.int64), {}
    for page in rows:
        frames, episodes = [], []
        for r in page:
            frame, histogram = _frame(r, blobs, index, feats[IMAGE]["shape"])
            episodes.append(_episode(frame, histogram, feats, data, meta))
            frames.append(frame)
            pixels += histogram
            index += 1
        files.setdefault(data.path, ShardStats()).add(page)
        data.write(frames)
        meta.write(episodes)
        if progress is not None:
            progress(len(page))
    return index, pixels, [stats.shard(name) for name, stats in files.items()]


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


def _episode(frame: dict, histogram: np.ndarray, feats: dict[str, dict], data: _Files, meta: _Files) -> dict:
    """The episode's row of meta/episodes, as lerobot's writer fills it: where its frame is, and
    each feature's stats over its one frame."""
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
        "data/chunk_index": data.chunk,
        "data/file_index": data.file,
        "dataset_from_index": index,
        "dataset_to_index": index + 1,
        **stats,
        "meta/episodes/chunk_index": meta.chunk,
        "meta/episodes/file_index": meta.file,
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


class _Files:
    """Parquet files at `template`'s chunk-{chunk_index}/file-{file_index}, rolled as lerobot's
    writer rolls them: the next file once one has passed `size_mb`, the next chunk folder after
    `chunks_size` files. `chunk` and `file` name where the next `write` goes."""

    def __init__(self, out: Path, template: str, schema: pa.Schema, size_mb: int, chunks_size: int) -> None:
        self.out, self.template, self.schema = out, template, schema
        self.limit, self.chunks_size = size_mb * 1024**2, chunks_size
        self.chunk = self.file = 0
        self.paths: list[Path] = []
        self._writer: pq.ParquetWriter | None = None

    @property
    def path(self) -> str:
        return self.template.format(chunk_index=self.chunk, file_index=self.file)

    def write(self, rows: list[dict]) -> None:
        path = self.out / self.path
        if self._writer is None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(path, self.schema)
            self.paths.append(path)
        self._writer.write_table(pa.Table.from_pylist(rows, schema=self.schema))
        if path.stat().st_size >= self.limit:
            self.close()
            self.chunk, self.file = (
                (self.chunk + 1, 0) if self.file == self.chunks_size - 1 else (self.chunk, self.file + 1)
            )

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> _Files:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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
    path.write_text(json.dumps(value, indent=4))
