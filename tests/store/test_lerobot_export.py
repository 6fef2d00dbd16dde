"""The LeRobotDataset export on a real store, read back by pyarrow alone.

The layout must be lerobot 0.6's v3.0 (info.json, episodes and tasks metadata, stats); every frame
must hold its episode's image (the same pixels), grasp and label; the stats must be those of the
data; what consent or a curator left out must not be there; an interrupted export must keep its
complete parts and finish into the same dataset as an export never interrupted. `make
lerobot-check` loads the same export with the real lerobot (bench/lerobot_check.py,
docs/lerobot.md): it needs Python 3.12.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from sqlalchemy import Engine, delete, tuple_
from sqlalchemy.orm import Session, sessionmaker
from support.episodes import make_episode
from support.interrupting import Interrupted, stop_after

from fleet.protocol import Grasp
from fleet.protocol.messages import Episode, decode_png, encode_png
from fleet.store import curation
from fleet.store.blobs import BlobStore
from fleet.store.database import open_engine, session_factory
from fleet.store.episodes import EpisodeStore
from fleet.store.errors import ExportError
from fleet.store.export_state import STATE, publish
from fleet.store.hf_export import export_hf
from fleet.store.lerobot_export import BINS, FLEET, TASK, export_lerobot, features
from fleet.store.schema import EpisodeRow, Home
from fleet.store.selection import Selection

H, W = 32, 48  # not square: a swapped height and width would show


class Store(NamedTuple):
    engine: Engine
    sessions: sessionmaker[Session]
    blobs: BlobStore
    ingest: EpisodeStore


def _home(sessions: sessionmaker[Session], home_id: str, scope: list[str]) -> None:
    with sessions.begin() as db:
        db.add(
            Home(
                home_id=home_id,
                name=home_id,
                created_at=0.0,
                consent_by="O",
                consent_at=1.0,
                consent_scope=scope,
            )
        )


@pytest.fixture
def store(store_url: str, tmp_path: Path) -> Iterator[Store]:
    """home-a's consent covers training, home-b's only collection; on SQLite and on PostgreSQL."""
    engine = open_engine(store_url)
    sessions = session_factory(engine)
    _home(sessions, "home-a", ["collect", "train"])
    _home(sessions, "home-b", ["collect"])
    blobs = BlobStore(tmp_path / "coord" / "blobs")
    yield Store(engine, sessions, blobs, EpisodeStore(engine, blobs))
    blobs.close()
    engine.dispose()


def _episodes(n: int, home_id: str = "home-a", first: int = 0, h: int = H, w: int = W) -> list[Episode]:
    """Episodes with distinct images and grasps; every other one in a session and by a model."""
    out = []
    for i in range(first, first + n):
        rgb = np.random.default_rng(i).integers(0, 256, (h, w, 3), dtype=np.uint8)
        grasp = Grasp(u=1.5 + i % w, v=0.25 + i % h, theta_deg=-90.0 + 10.0 * (i % 18), angle_bin=i % 18)
        extra = dict(session_id=f"s{i}", model_version="m20261201-000000-000") if i % 2 == 0 else {}
        out.append(
            make_episode(
                robot_id=f"r{i % 3}",
                home_id=home_id,
                seed=i,
                image_png=encode_png(rgb),
                image_width=w,
                image_height=h,
                grasp=grasp,
                success=i % 3 == 0,
                **extra,
            )
        )
    return out


def _rgb(png: bytes) -> np.ndarray:
    return cv2.cvtColor(decode_png(png, cv2.IMREAD_UNCHANGED), cv2.COLOR_BGR2RGB)


def _data(out: Path) -> list[dict]:
    return pq.read_table(out / "data").to_pylist()


def test_the_lerobot_export_writes_the_v3_layout(store: Store, tmp_path: Path) -> None:
    sessions, blobs = store.sessions, store.blobs
    a, b = _episodes(8), _episodes(2, home_id="home-b", first=100)
    store.ingest.store_batch(a + b)
    curation.flag(sessions, [a[1].episode_id], by="ana", reason="blurred")
    curation.relabel(sessions, a[2].episode_id, True, by="ana", reason="held")
    out = tmp_path / "lerobot"
    result = export_lerobot(sessions, blobs, out, Selection(), row_group_size=3)
    sent = {e.episode_id: e for e in a if e.episode_id != a[1].episode_id}
    n = len(sent)
    assert result.episodes == n == 7 and result.homes == ["home-a"]

    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 1
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (n, n, 1)
    assert info["splits"] == {"train": f"0:{n}"} and info["video_path"] is None
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["features"] == features(H, W)
    assert info["features"]["observation.image"] == {
        "dtype": "image",
        "shape": [H, W, 3],
        "names": ["height", "width", "channels"],
    }
    assert info["features"]["action"] == {"dtype": "float32", "shape": [3], "names": ["u", "v", "theta_deg"]}

    data = _data(out)
    assert [r["index"] for r in data] == [r["episode_index"] for r in data] == list(range(n))
    assert {r["episode_id"] for r in data} == set(sent)  # nor home-b's, nor the flagged one
    assert list(pq.read_schema(out / "data/chunk-000/file-000.parquet").names) == list(info["features"])
    meta = pq.ParquetFile(out / "data/chunk-000/file-000.parquet").metadata
    assert max(meta.row_group(i).num_rows for i in range(meta.num_row_groups)) <= 3  # memory: a row group
    for row in data:
        episode = sent[row["episode_id"]]
        assert np.array_equal(_rgb(row["observation.image"]["bytes"]), _rgb(episode.image_png))
        grasp = episode.grasp
        assert row["action"] == np.float32([grasp.u, grasp.v, grasp.theta_deg]).tolist()
        assert row["next.success"] is (episode.success or episode.episode_id == a[2].episode_id)
        assert row["robot_success"] is episode.success and row["flagged"] is False
        assert (row["robot_id"], row["home_id"]) == (episode.robot_id, "home-a")
        assert (row["session_id"], row["model_version"]) == (
            episode.session_id or "",
            episode.model_version or "",
        )
        assert (row["timestamp"], row["frame_index"], row["task_index"]) == (0.0, 0, 0)

    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in episodes] == list(range(n))
    for e, row in zip(episodes, data, strict=True):
        assert (e["length"], e["tasks"], e["dataset_from_index"], e["dataset_to_index"]) == (
            1,
            [TASK],
            row["index"],
            row["index"] + 1,
        )
        assert (e["data/chunk_index"], e["data/file_index"], e["meta/episodes/file_index"]) == (0, 0, 0)
        assert e["stats/action/mean"] == e["stats/action/q99"] == row["action"]
        assert e["stats/next.success/min"] == [row["next.success"]] and e["stats/action/count"] == [1]
        pixels = _rgb(row["observation.image"]["bytes"]).reshape(-1, 3) / 255
        assert np.allclose(np.ravel(e["stats/observation.image/mean"]), pixels.mean(axis=0))
    assert pq.read_table(out / "meta/tasks.parquet").to_pylist() == [{"task_index": 0, "task": TASK}]

    card = (out / "README.md").read_text()
    assert "relabelled by a curator: 1 (`next.success` is the curator's label, `robot_success`" in card
    assert "7 grasp attempts" in card and "1 LeRobotDataset v3.0 data files" in card
    assert "| `action` | float32[3] (u, v, theta_deg) |" in card and "LeRobotDataset(" in card
    assert "`home-b`: home home-b's consent does not cover 'train'" in card


def test_the_stats_are_those_of_the_data(store: Store, tmp_path: Path) -> None:
    store.ingest.store_batch(_episodes(20))
    out = tmp_path / "lerobot"
    export_lerobot(store.sessions, store.blobs, out, Selection(), row_group_size=6)
    stats = json.loads((out / "meta/stats.json").read_text())
    data = _data(out)
    assert set(stats) == {name for name, ft in features(H, W).items() if ft["dtype"] != "string"}

    actions = np.array([r["action"] for r in data], np.float64)
    action = stats["action"]
    assert action["count"] == [20] and action["min"] == actions.min(0).tolist()
    assert action["max"] == actions.max(0).tolist()
    assert np.allclose(action["mean"], actions.mean(0)) and np.allclose(action["std"], actions.std(0))
    # The middle of the histogram bin of the k-th smallest value, k = ceil(p n) (numpy's inverted_cdf).
    width = (actions.max(0) - actions.min(0)) / BINS
    for q, p in (("q01", 0.01), ("q50", 0.5), ("q99", 0.99)):
        exact = np.quantile(actions, p, axis=0, method="inverted_cdf")
        assert np.all(np.abs(np.array(action[q]) - exact) <= width / 2 + 1e-9), q
    success = stats["next.success"]
    assert (success["min"], success["max"]) == ([False], [True])  # bools, as lerobot keeps them
    assert np.isclose(success["mean"][0], np.mean([r["next.success"] for r in data]))
    assert stats["index"]["max"] == [19] and stats["frame_index"]["std"] == [0.0]

    pixels = np.concatenate([_rgb(r["observation.image"]["bytes"]).reshape(-1, 3) for r in data])
    image = {k: np.array(v) for k, v in stats["observation.image"].items()}
    assert image["mean"].shape == (3, 1, 1) and image["count"].tolist() == [20]
    assert np.allclose(image["mean"].ravel(), pixels.mean(0) / 255)
    assert np.allclose(image["std"].ravel(), pixels.std(0) / 255)
    assert np.array_equal(image["q10"].ravel(), np.quantile(pixels, 0.1, axis=0, method="inverted_cdf") / 255)
    assert np.array_equal(image["max"].ravel(), pixels.max(0) / 255)


def test_data_files_roll_over_by_size_and_into_chunks(store: Store, tmp_path: Path) -> None:
    # Noise PNGs of 256x256 are about 190 KB: a 1 MB file takes three row groups of two.
    store.ingest.store_batch(_episodes(14, h=256, w=256))
    out = tmp_path / "lerobot"
    result = export_lerobot(
        store.sessions, store.blobs, out, Selection(), row_group_size=2, file_size_mb=1, chunks_size=2
    )
    files = [s.file for s in result.files]
    assert files == [
        "data/chunk-000/file-000.parquet",
        "data/chunk-000/file-001.parquet",
        "data/chunk-001/file-000.parquet",
    ]
    assert sorted(str(p.relative_to(out)) for p in (out / "data").glob("*/*.parquet")) == files
    assert all((out / f).stat().st_size >= 1024**2 for f in files[:-1])
    assert sum(s.rows for s in result.files) == 14
    episodes = pq.read_table(out / "meta/episodes").to_pylist()
    info = json.loads((out / "meta/info.json").read_text())
    assert (info["chunks_size"], info["data_files_size_in_mb"]) == (2, 1)
    for e in episodes:  # each episode's metadata says where its frame is
        path = out / info["data_path"].format(
            chunk_index=e["data/chunk_index"], file_index=e["data/file_index"]
        )
        assert (
            e["episode_index"] in pq.read_table(path, columns=["episode_index"])["episode_index"].to_pylist()
        )


def test_an_export_replaces_its_own_and_refuses_other_folders(store: Store, tmp_path: Path) -> None:
    sessions, blobs = store.sessions, store.blobs
    a = _episodes(5)
    store.ingest.store_batch(a)
    out = tmp_path / "lerobot"
    export_lerobot(sessions, blobs, out, Selection())
    curation.flag(sessions, [a[0].episode_id], by="ana", reason="blurred")
    assert export_lerobot(sessions, blobs, out, Selection()).episodes == 4
    assert a[0].episode_id not in {r["episode_id"] for r in _data(out)} and len(_data(out)) == 4
    assert json.loads((out / "meta/info.json").read_text())["total_episodes"] == 4

    # A selection of nothing (a mistyped home) is refused and costs the earlier export nothing.
    with pytest.raises(ExportError, match="left as it was"):
        export_lerobot(sessions, blobs, out, Selection(homes=("home-typo",)))
    assert json.loads((out / "meta/info.json").read_text())["total_episodes"] == 4 and len(_data(out)) == 4

    with sessions.begin() as db:  # consent withdrawn: the earlier export goes, and nothing replaces it
        db.get(Home, "home-a").consent_withdrawn_at = 1.0
    with pytest.raises(ExportError, match="removed: the episodes of home-a may no longer leave"):
        export_lerobot(sessions, blobs, out, Selection())
    assert not (out / "data").exists() and not (out / "meta").exists() and not (out / "README.md").exists()
    with sessions.begin() as db:  # the folder is still ours: consent given again, it exports there
        db.get(Home, "home-a").consent_withdrawn_at = None
    assert export_lerobot(sessions, blobs, out, Selection()).episodes == 4

    export_hf(sessions, blobs, tmp_path / "hf", Selection(require_consent=False))
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    for folder in (tmp_path / "hf", tmp_path / "other"):
        with pytest.raises(ExportError, match="empty folder"):
            export_lerobot(sessions, blobs, folder, Selection(require_consent=False))
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"


def test_flagged_episodes_are_exported_marked_only_when_asked_for(store: Store, tmp_path: Path) -> None:
    a = _episodes(4)
    store.ingest.store_batch(a)
    curation.flag(store.sessions, [a[1].episode_id], by="ana", reason="blurred")
    out = tmp_path / "lerobot"
    assert export_lerobot(store.sessions, store.blobs, out, Selection(include_flagged=True)).episodes == 4
    assert {r["episode_id"] for r in _data(out) if r["flagged"]} == {a[1].episode_id}
    assert "Flagged episodes are included (1), marked in `flagged`." in (out / "README.md").read_text()


def test_images_of_two_sizes_are_refused(store: Store, tmp_path: Path) -> None:
    store.ingest.store_batch(_episodes(2) + _episodes(1, first=10, h=64, w=64))
    with pytest.raises(ExportError, match="more than one size"):
        export_lerobot(store.sessions, store.blobs, tmp_path / "lerobot", Selection())


@pytest.mark.slow
def test_the_export_command_writes_a_lerobot_dataset(store: Store, store_url: str, tmp_path: Path) -> None:
    store.ingest.store_batch(_episodes(5))
    out = tmp_path / "lerobot"
    command = [sys.executable, "-m", "fleet", "export", str(out), "--format", "lerobot"]
    result = subprocess.run(
        [*command, "--data-dir", str(tmp_path / "coord"), "--db", store_url],
        capture_output=True,
        text=True,
        env={"COLUMNS": "200", "PATH": "/usr/bin:/bin"},
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert (
        f"exported 5 episodes of 1 homes to {out} as a LeRobotDataset (v3.0): 1 data files;" in result.stdout
    )
    assert len(_data(out)) == 5 and set(FLEET) <= set(_data(out)[0])

    again = subprocess.run(
        [*command, "--data-dir", str(tmp_path / "coord"), "--db", store_url],
        capture_output=True,
        text=True,
        env={"COLUMNS": "200", "PATH": "/usr/bin:/bin"},
    )
    assert again.returncode == 0, again.stdout + again.stderr
    assert "(v3.0): 1 data files, 1 kept from the earlier run;" in again.stdout


# Noise PNGs of 256x256 are about 190 KB: parts of 1 MB hold six episodes of rows groups of two,
# two parts to a chunk.
BIG, SMALL_FILES = 256, dict(row_group_size=2, file_size_mb=1, chunks_size=2)
LOCATION = ["data/chunk_index", "data/file_index", "meta/episodes/chunk_index", "meta/episodes/file_index"]


def _table(out: Path, folder: str) -> pa.Table:
    """The Parquet files of `folder` (data, meta/episodes) that lerobot reads, in its order: its
    own glob, which no hidden partial file matches."""
    return pa.concat_tables(pq.read_table(p) for p in sorted((out / folder).glob("*/*.parquet")))


def _files(out: Path) -> dict[str, tuple[int, int, bytes]]:
    """Every file of the data and episodes folders, hidden ones too: inode, mtime and bytes."""
    paths = [p for folder in ("data", "meta/episodes") for p in (out / folder).glob("*/*")]
    return {str(p.relative_to(out)): (p.stat().st_ino, p.stat().st_mtime_ns, p.read_bytes()) for p in paths}


def _json(out: Path, name: str) -> dict:
    return json.loads((out / name).read_text())


def _card(out: Path) -> str:
    """The dataset card less the minute it was written."""
    return re.sub(r" on \d{4}-\d\d-\d\d \d\d:\d\d UTC", "", (out / "README.md").read_text())


def test_an_interrupted_export_resumes_into_the_same_dataset(store: Store, tmp_path: Path) -> None:
    sessions, blobs = store.sessions, store.blobs
    store.ingest.store_batch(_episodes(14, h=BIG, w=BIG))
    whole = export_lerobot(sessions, blobs, tmp_path / "whole", Selection(), **SMALL_FILES)
    assert len(whole.files) == 3  # the last one in the second chunk
    out, first = tmp_path / "lerobot", whole.files[0].rows
    with pytest.raises(Interrupted):  # a row group into the second part
        export_lerobot(sessions, blobs, out, Selection(), progress=stop_after(first + 2), **SMALL_FILES)
    complete = ["data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet"]
    assert [p["file"] for p in _json(out, STATE)["parts"]] == complete[:1]
    half = ["data/chunk-000/.file-001.parquet.partial", "meta/episodes/chunk-000/.file-001.parquet.partial"]
    before = _files(out)
    assert sorted(before) == sorted(complete + half)
    # The half-written part is never read, and the export does not load without its info.json.
    assert pq.read_table(out / "data").num_rows == _table(out, "data").num_rows == first
    assert _table(out, "meta/episodes").num_rows == first and not (out / "meta/info.json").exists()

    done = export_lerobot(sessions, blobs, out, Selection(), **SMALL_FILES)
    assert (done.resumed, done.restarted, done.episodes) == (1, None, 14)
    after = _files(out)
    assert {name: after[name] for name in complete} == {name: before[name] for name in complete}
    assert sorted(after) == sorted(_files(whole.out))  # the same parts, and no hidden file left
    for folder in ("data", "meta/episodes"):
        assert _table(out, folder).equals(_table(whole.out, folder), check_metadata=True), folder
    for name in ("meta/info.json", "meta/stats.json"):
        assert _json(out, name) == _json(whole.out, name), name
    assert pq.read_table(out / "meta/tasks.parquet").equals(pq.read_table(whole.out / "meta/tasks.parquet"))
    assert _card(out) == _card(whole.out) and done.files == whole.files


def test_a_finished_export_run_again_adds_the_episodes_stored_since(store: Store, tmp_path: Path) -> None:
    sessions, blobs = store.sessions, store.blobs
    store.ingest.store_batch(_episodes(5))
    out = tmp_path / "lerobot"
    export_lerobot(sessions, blobs, out, Selection())
    earlier = _files(out)
    new = _episodes(3, first=5)
    store.ingest.store_batch(new)
    told: list[int] = []
    grown = export_lerobot(sessions, blobs, out, Selection(), progress=told.append)
    assert (grown.resumed, grown.restarted, grown.episodes, told) == (1, None, 8, [5, 3])
    assert _files(out).items() >= earlier.items()
    assert [p.file for p in grown.files] == [
        "data/chunk-000/file-000.parquet",
        "data/chunk-000/file-001.parquet",
    ]
    data = _table(out, "data").to_pylist()
    assert [r["index"] for r in data] == [r["episode_index"] for r in data] == list(range(8))
    assert {r["episode_id"] for r in data[5:]} == {e.episode_id for e in new}
    episodes = _table(out, "meta/episodes").to_pylist()
    assert [(e["episode_index"], e["dataset_from_index"], e["data/file_index"]) for e in episodes] == [
        (i, i, int(i >= 5)) for i in range(8)
    ]
    assert all(e["meta/episodes/file_index"] == e["data/file_index"] for e in episodes)
    assert _json(out, "meta/info.json")["total_episodes"] == 8

    # The same dataset as the eight exported at once, but for where each episode's frame lies.
    whole = export_lerobot(sessions, blobs, tmp_path / "whole", Selection())
    assert _table(out, "data").equals(_table(whole.out, "data"))
    assert (
        _table(out, "meta/episodes")
        .drop_columns(LOCATION)
        .equals(_table(whole.out, "meta/episodes").drop_columns(LOCATION))
    )
    stats, whole_stats = _json(out, "meta/stats.json"), _json(whole.out, "meta/stats.json")
    assert stats.keys() == whole_stats.keys() and stats["index"]["count"] == [8]
    assert stats["observation.image"] == whole_stats["observation.image"]  # summed histograms: exact
    for name in stats.keys() - {"observation.image"}:
        for stat, value in stats[name].items():
            assert np.allclose(value, whole_stats[name][stat]), (name, stat)


def test_a_change_that_makes_the_parts_wrong_starts_the_export_over(store: Store, tmp_path: Path) -> None:
    sessions, blobs = store.sessions, store.blobs
    a = _episodes(6)
    store.ingest.store_batch(a)
    out = tmp_path / "lerobot"
    export_lerobot(sessions, blobs, out, Selection())
    curation.flag(sessions, [a[2].episode_id], by="ana", reason="blurred")
    redone = export_lerobot(sessions, blobs, out, Selection())
    assert (redone.resumed, redone.episodes) == (0, 5) and "flagged" in redone.restarted
    data = _data(out)
    assert a[2].episode_id not in {r["episode_id"] for r in data}
    assert [r["index"] for r in data] == list(range(5))

    resized = export_lerobot(sessions, blobs, out, Selection(), file_size_mb=1)
    assert resized.resumed == 0 and "another size" in resized.restarted and len(_data(out)) == 5
    same = export_lerobot(sessions, blobs, out, Selection(), file_size_mb=1)
    assert (same.resumed, same.restarted) == (1, None)


def test_files_no_recorded_part_holds_are_removed(store: Store, tmp_path: Path) -> None:
    sessions, blobs = store.sessions, store.blobs
    store.ingest.store_batch(_episodes(14, h=BIG, w=BIG))
    out = tmp_path / "lerobot"
    with pytest.raises(Interrupted):
        export_lerobot(sessions, blobs, out, Selection(), progress=stop_after(8), **SMALL_FILES)
    # As if the run had died between renaming the second part and recording it ...
    for name in ("data/chunk-000/file-001.parquet", "meta/episodes/chunk-000/file-001.parquet"):
        publish(out / name)
    # ... and the episodes after the first part had gone since: nothing would write over it.
    (kept,) = _json(out, STATE)["parts"]
    with sessions.begin() as db:
        db.execute(
            delete(EpisodeRow).where(
                tuple_(EpisodeRow.received_at, EpisodeRow.episode_id) > tuple_(*kept["last"])
            )
        )
    done = export_lerobot(sessions, blobs, out, Selection(), **SMALL_FILES)
    assert (done.resumed, done.episodes) == (1, kept["rows"])
    assert sorted(_files(out)) == [
        "data/chunk-000/file-000.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
    ]
    assert _table(out, "data").num_rows == _json(out, "meta/info.json")["total_episodes"] == kept["rows"]
