"""`make lerobot-check`: `fleet export --format lerobot`, loaded and checked by the real lerobot.

    make lerobot-check            # builds .venv-lerobot once (lerobot 0.6, its own torch), then this
    .venv/bin/python bench/lerobot_check.py --lerobot-python .venv-lerobot/bin/python

lerobot 0.6 needs Python >= 3.12 and torch < 2.12, so it cannot share the project's virtualenv, and
this script runs twice. In the project's venv it builds a store of synthetic episodes (two homes,
one without consent to train), exports it three times (with `fleet export OUT --format lerobot` in
a process of its own; with small data files, so that they roll over into a second chunk; and the
same again, interrupted a row group into its second part, then run again to resume), and writes
what each frame must hold to expected.json. Then it runs itself in lerobot's venv with --load,
offline: LeRobotDataset(repo_id, root=OUT) loads each export, every frame is checked against
expected.json, the resumed export is compared with the uninterrupted one frame for frame, a
DataLoader batches it, lerobot's split_dataset splits it (which reads the episodes' stats), and
its files are compared with those lerobot writes itself for the same features. It prints what it
checked; docs/lerobot.md holds a run. Not part of `make test`.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # only in lerobot's venv
    import numpy as np
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

REPO = Path(__file__).resolve().parents[1]
H, W = 96, 128  # not square: a swapped height and width would show
# home-a's episodes (exported, but a flagged one: in files of 1 MB, 32 each, three files) and home-b's
# (no consent to train)
EPISODES, REFUSED = 80, 6
REPO_ID = "fleet/grasps"
SMALL_FILES = {"row_group_size": 8, "file_size_mb": 1, "chunks_size": 2}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lerobot-python", type=Path, help="the Python of lerobot's venv (.venv-lerobot)")
    parser.add_argument("--load", nargs="+", type=Path, help="(in lerobot's venv) the exports to check")
    parser.add_argument("--expected", type=Path, help="(in lerobot's venv) what the frames must hold")
    parser.add_argument(
        "--resumed", type=Path, help="(in lerobot's venv) the last --load export, interrupted then resumed"
    )
    args = parser.parse_args()
    if args.load:
        check_with_lerobot(args.load, args.resumed, json.loads(args.expected.read_text()))
    else:
        sys.exit(export_and_check(args.lerobot_python or REPO / ".venv-lerobot/bin/python"))


# ---- In the project's venv: the store, the exports, what they must hold. ----


def export_and_check(lerobot_python: Path) -> int:
    with tempfile.TemporaryDirectory(prefix="lerobot-check-") as tmp:
        root = Path(tmp)
        expected = build_store(root / "coord")
        cli, small, resumed = root / "export-cli", root / "export-small-files", root / "export-resumed"
        command = [sys.executable, "-m", "fleet", "export", str(cli), "--format", "lerobot"]
        done = subprocess.run([*command, "--data-dir", str(root / "coord")], capture_output=True, text=True)
        print(f"$ fleet export {cli.name} --format lerobot --data-dir coord\n{done.stdout.strip()}")
        if done.returncode:
            print(done.stderr)
            return done.returncode
        export_small_files(root / "coord", small, resumed)
        (root / "expected.json").write_text(json.dumps(expected))
        env = dict(os.environ, HF_HOME=str(root / "hf"), HF_HUB_OFFLINE="1", TQDM_DISABLE="1")
        load = [str(lerobot_python), __file__, "--load", str(cli), str(small), "--resumed", str(resumed)]
        return subprocess.run([*load, "--expected", str(root / "expected.json")], env=env).returncode


def build_store(data: Path) -> dict:
    """A store with EPISODES episodes of home-a (one relabelled, one flagged) and REFUSED of home-b;
    what the exported ones must hold."""
    import numpy as np

    from fleet.protocol import Battery, Episode, Grasp
    from fleet.protocol.messages import encode_png
    from fleet.store import curation
    from fleet.store.blobs import BlobStore
    from fleet.store.database import open_engine, session_factory, sqlite_url
    from fleet.store.episodes import EpisodeStore
    from fleet.store.schema import Home

    engine = open_engine(sqlite_url(data / "fleet.db"))
    with session_factory(engine).begin() as db:
        for home, scope in (("home-a", ["collect", "train"]), ("home-b", ["collect"])):
            db.add(
                Home(
                    home_id=home,
                    name=home,
                    created_at=0.0,
                    consent_by="O",
                    consent_at=1.0,
                    consent_scope=scope,
                )
            )
    rng = np.random.default_rng(0)
    episodes, frames = [], {}
    for i in range(EPISODES + REFUSED):
        rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        grasp = Grasp(
            u=float(rng.uniform(0, W - 1)),
            v=float(rng.uniform(0, H - 1)),
            theta_deg=-90.0 + 10 * (i % 18),
            angle_bin=i % 18,
        )
        episode = Episode(
            episode_id=str(uuid.uuid4()),
            robot_id=f"r{i % 4}",
            home_id="home-a" if i < EPISODES else "home-b",
            session_id=f"s{i // 8}" if i % 2 else None,
            model_version="m20261201-000000-000" if i % 3 else None,
            time=1000.0 + i,
            image_png=encode_png(rgb),
            image_width=W,
            image_height=H,
            grasp=grasp,
            success=bool(rng.random() < 0.3),
            battery=Battery(base=0.8, computer=0.9),
            base_pose=(0.0, 0.0, 0.0),
        )
        episodes.append(episode)
        frames[episode.episode_id] = {
            "action": np.float32([grasp.u, grasp.v, grasp.theta_deg]).tolist(),
            "success": episode.success,
            "robot_success": episode.success,
            **{k: getattr(episode, k) or "" for k in ("robot_id", "home_id", "session_id", "model_version")},
            "rgb_sha256": hashlib.sha256(rgb.tobytes()).hexdigest(),
        }
    blobs = BlobStore(data / "blobs")
    EpisodeStore(engine, blobs).store_batch(episodes)
    blobs.close()
    relabelled, flagged = episodes[0].episode_id, episodes[1].episode_id
    curation.relabel(session_factory(engine), relabelled, not episodes[0].success, by="check", reason="check")
    curation.flag(session_factory(engine), [flagged], by="check", reason="check")
    engine.dispose()
    frames[relabelled]["success"] = not episodes[0].success
    left_out = {k for k, v in frames.items() if v["home_id"] == "home-b"} | {flagged}
    return {
        "shape": [H, W],
        "frames": {k: v for k, v in frames.items() if k not in left_out},
        "left_out": sorted(left_out),
        "relabelled": relabelled,
    }


class Interrupted(Exception):
    """Raised from an export's progress callback, as Ctrl-C would stop it."""


def export_small_files(data: Path, out: Path, resumed: Path) -> None:
    """The same export in data files of 1 MB, two to a chunk: three files, two chunk folders; and
    again into `resumed`, interrupted a row group into its second part, then run again."""
    from fleet.store.blobs import BlobStore
    from fleet.store.database import open_engine, session_factory, sqlite_url
    from fleet.store.lerobot_export import export_lerobot
    from fleet.store.selection import Selection

    engine = open_engine(sqlite_url(data / "fleet.db"))
    sessions, blobs = session_factory(engine), BlobStore(data / "blobs")
    result = export_lerobot(sessions, blobs, out, Selection(), **SMALL_FILES)
    print(f"export_lerobot({out.name}, file_size_mb=1, chunks_size=2): {[s.file for s in result.files]}")
    stop = result.files[0].rows + SMALL_FILES["row_group_size"]
    seen = [0]

    def progress(n: int) -> None:
        seen[0] += n
        if seen[0] >= stop:
            raise Interrupted

    try:
        export_lerobot(sessions, blobs, resumed, Selection(), progress=progress, **SMALL_FILES)
    except Interrupted:
        pass
    again = export_lerobot(sessions, blobs, resumed, Selection(), **SMALL_FILES)
    assert (again.resumed, again.restarted) == (1, None), (again.resumed, again.restarted)
    print(
        f"export_lerobot({resumed.name}, the same): interrupted after {stop} episodes, then run again: "
        f"{again.resumed} part kept, {len(again.files)} data files in all"
    )
    blobs.close()
    engine.dispose()


# ---- In lerobot's venv: load, check, compare. ----


def check_with_lerobot(outs: list[Path], resumed: Path, expected: dict) -> None:
    import importlib.metadata
    import logging

    # torchcodec decodes videos and wants FFmpeg's shared libraries; there are no videos here.
    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    print(
        f"lerobot {importlib.metadata.version('lerobot')}, Python {sys.version.split()[0]}, "
        f"torch {torch.__version__}, datasets {importlib.metadata.version('datasets')}"
    )
    for out in outs:
        dataset = LeRobotDataset(REPO_ID, root=out)
        check_frames(dataset, expected, out.name)
    again = LeRobotDataset(REPO_ID, root=resumed)
    check_frames(again, expected, resumed.name)
    check_same(dataset, again, f"{resumed.name} and {outs[-1].name}")
    check_batches(dataset, expected)
    check_one_episode(outs[-1], expected)
    check_split(dataset, expected, outs[-1].parent / "split")
    compare_with_lerobots_own(dataset, outs[-1].parent / "reference")
    print("lerobot-check: all checks passed")


def check_frames(dataset: LeRobotDataset, expected: dict, name: str) -> None:
    import torch

    frames, (h, w) = expected["frames"], expected["shape"]
    info = dataset.meta.info
    assert info.codebase_version == "v3.0", info.codebase_version
    assert dataset.num_episodes == len(dataset) == info.total_frames == len(frames), dataset.num_episodes
    seen = set()
    for i in range(len(dataset)):
        item = dataset[i]
        want = frames[item["episode_id"]]
        image = item["observation.image"]
        assert image.dtype == torch.float32 and tuple(image.shape) == (3, h, w), (image.dtype, image.shape)
        assert 0.0 <= image.min() and image.max() <= 1.0
        assert _rgb_sha256(image) == want["rgb_sha256"], f"frame {i}: not the image sent"
        assert item["action"].dtype == torch.float32 and torch.equal(
            item["action"], torch.tensor(want["action"])
        )
        assert item["next.success"].item() is want["success"] and item["flagged"].item() is False
        assert item["robot_success"].item() is want["robot_success"]
        for key in ("robot_id", "home_id", "session_id", "model_version"):
            assert item[key] == want[key], (key, item[key], want[key])
        assert item["episode_index"].item() == item["index"].item() == i and item["frame_index"].item() == 0
        assert item["task"] == "grasp an object" and item["timestamp"].item() == 0.0
        seen.add(item["episode_id"])
    assert seen == set(frames) and not seen & set(expected["left_out"])
    relabelled = frames[expected["relabelled"]]
    assert relabelled["success"] is not relabelled["robot_success"]
    files = sorted({(e["data/chunk_index"], e["data/file_index"]) for e in dataset.meta.episodes})
    print(
        f"{name}: LeRobotDataset({REPO_ID!r}, root=...) loaded {dataset.num_episodes} episodes, "
        f"{len(dataset)} frames in data files (chunk, file) {files}; every frame checked: "
        f"observation.image a float32 (3, {h}, {w}) tensor in [0, 1] with the pixels sent, action the "
        "grasp (u, v, theta_deg) sent, next.success the label (the curator's where relabelled, "
        "robot_success the robot's), robot/home/session/model, indices, task; neither home-b's nor the "
        "flagged one"
    )


def check_same(dataset: LeRobotDataset, other: LeRobotDataset, names: str) -> None:
    """The two datasets hold the same frames (every feature, the decoded image included), the same
    episodes' metadata (as lerobot's reader loads meta/episodes, their stats included) and the same
    stats."""
    import numpy as np
    import torch
    from lerobot.datasets.io_utils import load_nested_dataset

    assert len(dataset) == len(other), (len(dataset), len(other))
    for i in range(len(dataset)):
        a, b = dataset[i], other[i]
        assert a.keys() == b.keys(), (i, a.keys() ^ b.keys())
        for key, value in a.items():
            same = torch.equal(value, b[key]) if isinstance(value, torch.Tensor) else value == b[key]
            assert same, f"frame {i}: {key} differs"
    episodes = [load_nested_dataset(Path(d.root) / "meta/episodes").to_list() for d in (dataset, other)]
    assert episodes[0] == episodes[1], "meta/episodes differ"  # with the episodes' stats, which meta drops
    assert dataset.meta.stats.keys() == other.meta.stats.keys()
    for name, stats in dataset.meta.stats.items():
        assert stats.keys() == other.meta.stats[name].keys(), name
        assert all(np.array_equal(v, other.meta.stats[name][k]) for k, v in stats.items()), name
    print(
        f"{names}: the same {len(dataset)} frames, every feature (the decoded image too), the same "
        "episodes' metadata (meta/episodes, stats included) and the same meta.stats"
    )


def _rgb_sha256(image: torch.Tensor) -> str:
    """sha256 of a (3, H, W) tensor in [0, 1] as the H x W x 3 bytes it was made of."""
    import torch

    pixels = (image * 255).round().to(torch.uint8).permute(1, 2, 0).contiguous()
    return hashlib.sha256(pixels.numpy().tobytes()).hexdigest()


def check_batches(dataset: LeRobotDataset, expected: dict) -> None:
    import numpy as np
    import torch

    batch = next(iter(torch.utils.data.DataLoader(dataset, batch_size=16, shuffle=True)))
    h, w = expected["shape"]
    assert tuple(batch["observation.image"].shape) == (16, 3, h, w) and tuple(batch["action"].shape) == (
        16,
        3,
    )
    assert len(batch["robot_id"]) == 16 and all(isinstance(s, str) for s in batch["session_id"])
    actions = np.array([f["action"] for f in expected["frames"].values()])
    stats = dataset.meta.stats
    assert np.allclose(stats["action"]["mean"], actions.mean(0)) and np.allclose(
        stats["action"]["std"], actions.std(0)
    )
    assert np.allclose(
        stats["action"]["q50"], np.quantile(actions, 0.5, axis=0, method="inverted_cdf"), atol=0.02
    )
    assert stats["observation.image"]["mean"].shape == (3, 1, 1)
    print(
        "DataLoader(batch_size=16, shuffle=True): observation.image (16, 3, H, W), action (16, 3), the "
        f"fleet's strings as lists; meta.stats: action mean {np.round(stats['action']['mean'], 2).tolist()}, "
        f"q50 {np.round(stats['action']['q50'], 2).tolist()} = the grasps'"
    )


def check_one_episode(out: Path, expected: dict) -> None:
    """One episode of the last chunk, alone."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    last = len(expected["frames"]) - 1
    dataset = LeRobotDataset(REPO_ID, root=out, episodes=[last])
    item = dataset[0]
    assert len(dataset) == 1 and item["episode_index"].item() == last
    assert dataset.meta.episodes[last]["data/chunk_index"] == 1, "not in the second chunk"
    assert torch.equal(item["action"], torch.tensor(expected["frames"][item["episode_id"]]["action"]))
    print(f"LeRobotDataset(..., episodes=[{last}]): one frame, from the second chunk, the grasp sent")


def check_split(dataset: LeRobotDataset, expected: dict, where: Path) -> None:
    import torch
    from lerobot.datasets.dataset_tools import split_dataset

    splits = split_dataset(dataset, {"train": 0.75, "val": 0.25}, output_dir=where)
    sizes = {name: split.num_episodes for name, split in splits.items()}
    assert sum(sizes.values()) == len(expected["frames"]), sizes
    for split in splits.values():
        for i in range(len(split)):
            item = split[i]
            assert torch.equal(item["action"], torch.tensor(expected["frames"][item["episode_id"]]["action"]))
    print(f"lerobot split_dataset(train 0.75, val 0.25): {sizes} episodes, every frame still its grasp")


def compare_with_lerobots_own(dataset: LeRobotDataset, where: Path) -> None:
    """Our files against those lerobot writes itself (LeRobotDataset.create, add_frame, save_episode)
    for the same features: the same info.json keys and features, the same Parquet columns and
    types in the data, episodes and tasks files, the same stats."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.utils.constants import DEFAULT_FEATURES

    features = {k: v for k, v in dataset.meta.features.items() if k not in DEFAULT_FEATURES}
    reference = LeRobotDataset.create(
        "fleet/reference", fps=1, root=where, features=features, use_videos=False
    )
    rng = np.random.default_rng(0)
    for _ in range(2):
        frame = {name: _some_value(ft, rng) for name, ft in features.items()}
        reference.add_frame({**frame, "task": "grasp an object"})
        reference.save_episode()
    reference.finalize()
    ours, theirs = Path(dataset.root), where
    _same(_info(ours), _info(theirs), "meta/info.json keys")
    _same(dataset.meta.features, LeRobotDataset("fleet/reference", root=where).meta.features, "features")
    for relative in (
        "data/chunk-000/file-000.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "meta/tasks.parquet",
    ):
        _same(_columns(ours / relative), _columns(theirs / relative), relative)
    _same(_stat_keys(ours), _stat_keys(theirs), "meta/stats.json features and stats")
    print(
        "layout: the same info.json keys and features, the same Parquet columns and types (data, episodes, "
        "tasks) and the same stats.json keys as the dataset lerobot writes itself for these features"
    )


def _some_value(ft: dict, rng: np.random.Generator) -> object:
    """A value of the feature, as lerobot's add_frame takes it."""
    import numpy as np

    if ft["dtype"] == "image":
        return rng.integers(0, 256, ft["shape"], dtype=np.uint8)
    return "x" if ft["dtype"] == "string" else np.ones(ft["shape"], ft["dtype"])


def _info(root: Path) -> list[str]:
    return sorted(json.loads((root / "meta/info.json").read_text()))


def _columns(path: Path) -> dict[str, str]:
    """Each column's Arrow type, the names of list items aside (pyarrow's 'element', datasets' 'item')."""
    import pyarrow.parquet as pq

    return {f.name: str(f.type).replace("element: ", "item: ") for f in pq.read_schema(path)}


def _stat_keys(root: Path) -> dict[str, list[str]]:
    stats = json.loads((root / "meta/stats.json").read_text())
    return {name: sorted(s) for name, s in sorted(stats.items())}


def _same(ours: object, theirs: object, what: str) -> None:
    assert ours == theirs, f"{what} differ from lerobot's own:\n  ours:   {ours}\n  theirs: {theirs}"


if __name__ == "__main__":
    main()
