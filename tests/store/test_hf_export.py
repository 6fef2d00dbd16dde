"""The HF export on a real store, read back by the real `datasets` and by pyarrow alone; resuming it.

Every field must come back as stored, images as the same pixels; what consent or a curator left
out must not be there; an interrupted export must keep its complete shards and finish the rest.
"""

from __future__ import annotations

import hashlib
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import cv2
import datasets
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session, sessionmaker
from support.episodes import make_episode
from support.interrupting import Interrupted, stop_after

from fleet.protocol import Grasp
from fleet.protocol.messages import GroundTruth, decode_png, encode_png
from fleet.store import curation
from fleet.store.blobs import BlobStore
from fleet.store.database import open_engine, session_factory
from fleet.store.episodes import EpisodeStore
from fleet.store.errors import ExportError
from fleet.store.export import Selection, export_folder
from fleet.store.hf_export import FIELDS, export_hf
from fleet.store.schema import EpisodeRow, Home
from learner.data import read_records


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


def _episodes(n: int, home_id: str = "home-a", first_seed: int = 0) -> list:
    """Episodes of every kind: with the simulator's ground truth, a depth image, a session and a
    model, a world position; and without."""
    out = []
    for i in range(first_seed, first_seed + n):
        rich = i % 2 == 0
        extra = (
            dict(
                session_id=f"s{i}",
                model_version="m20261201-000000-000",
                depth_png=encode_png(np.full((64, 64), 1000 + i, np.uint16)),
                ground_truth=GroundTruth(executed_u=30.5, executed_v=20.25, patch_index=i % 9),
                grasp=Grasp(u=12.5, v=40.0, theta_deg=-30.0, angle_bin=6, world_xyz=(0.1, -0.2, 0.0)),
            )
            if rich
            else {}
        )
        out.append(make_episode(robot_id=f"r{i % 3}", home_id=home_id, seed=i, success=i % 4 == 0, **extra))
    return out


class Store(NamedTuple):
    engine: Engine
    sessions: sessionmaker[Session]
    blobs: BlobStore
    ingest: EpisodeStore


@pytest.fixture
def store(store_url: str, tmp_path: Path) -> Iterator[Store]:
    """A store with two homes (home-a's consent covers training, home-b's only collection), on
    SQLite and on PostgreSQL; its images in tmp_path/coord/blobs."""
    engine = open_engine(store_url)
    sessions = session_factory(engine)
    _home(sessions, "home-a", ["collect", "train"])
    _home(sessions, "home-b", ["collect"])  # no consent to train: never exported
    blobs = BlobStore(tmp_path / "coord" / "blobs")
    ingest = EpisodeStore(engine, blobs)
    yield Store(engine, sessions, blobs, ingest)
    blobs.close()
    engine.dispose()


def _pixels(png: bytes) -> np.ndarray:
    """What the PNG holds: RGB (OpenCV decodes to BGR), or the 16-bit depth as it is."""
    image = decode_png(png, cv2.IMREAD_UNCHANGED)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if image.ndim == 3 else image


def _rows(sessions: sessionmaker[Session]) -> dict[str, EpisodeRow]:
    with sessions() as db:
        return {e.episode_id: e for e in db.scalars(select(EpisodeRow))}


def test_the_hf_export_loads_with_datasets_and_with_pyarrow_alone(store: Store, tmp_path: Path) -> None:
    sessions, blobs, ingest = store.sessions, store.blobs, store.ingest
    a, b = _episodes(7), _episodes(2, home_id="home-b", first_seed=100)
    ingest.store_batch(a + b)
    curation.flag(sessions, [a[1].episode_id], by="ana", reason="blurred")
    curation.relabel(sessions, a[2].episode_id, True, by="ana", reason="held")
    out = tmp_path / "hf"
    result = export_hf(sessions, blobs, out, Selection(), shard_size=4, row_group_size=3)
    expected = {e.episode_id for e in a} - {a[1].episode_id}
    assert result.episodes == 6 and len(result.shards) == 2 and result.homes == ["home-a"]

    loaded = datasets.load_dataset("parquet", data_dir=str(out), cache_dir=str(tmp_path / "cache"))["train"]
    assert set(loaded.column_names) == set(FIELDS) and len(loaded) == 6
    stored, sent = _rows(sessions), {e.episode_id: e for e in a}
    assert {row["episode_id"] for row in loaded} == expected
    for row in loaded:
        db = stored[row["episode_id"]]
        for name in FIELDS:
            if name not in ("image", "depth", "ground_truth"):
                assert row[name] == getattr(db, name), name
        message = sent[row["episode_id"]]
        assert isinstance(row["image"], Image.Image)
        assert np.array_equal(np.asarray(row["image"]), _pixels(message.image_png))
        if message.depth_png is None:
            assert row["depth"] is None and row["ground_truth"] is None
        else:
            assert np.array_equal(np.asarray(row["depth"]), _pixels(message.depth_png))
            assert row["ground_truth"] == message.ground_truth.model_dump()
    relabelled = loaded.filter(lambda r: r["episode_id"] == a[2].episode_id)[0]
    assert (relabelled["success"], relabelled["original_success"]) == (True, False)

    table = pq.read_table(out / "data")
    assert table.num_rows == 6
    for image, sha in zip(table["image"].to_pylist(), table["image_sha256"].to_pylist(), strict=True):
        assert hashlib.sha256(image["bytes"]).hexdigest() == sha
    for shard in result.shards:  # memory holds a row group at most
        meta = pq.ParquetFile(out / shard.file).metadata
        assert max(meta.row_group(i).num_rows for i in range(meta.num_row_groups)) <= 3

    card = (out / "README.md").read_text()
    assert "6 grasp attempts" in card and "Exported by Fleet 0.1.0" in card
    assert "| r0 | 3 |" in card and "| r1 | 1 |" in card and "| r2 | 2 |" in card  # a[1] (r1) is flagged
    assert "| home-a | 6 |" in card and "`home-b`: home home-b's consent does not cover 'train'" in card
    assert "left out (1 in the exported homes)" in card and "| `ground_truth` | struct of" in card


def test_flagged_episodes_leave_every_export_unless_asked_for(store: Store, tmp_path: Path) -> None:
    sessions, blobs, ingest = store.sessions, store.blobs, store.ingest
    a = _episodes(4)
    ingest.store_batch(a)
    curation.flag(sessions, [a[0].episode_id], by="ana", reason="blurred")
    assert export_folder(sessions, blobs, tmp_path / "folder", Selection()) == 3
    assert a[0].episode_id not in {r.episode_id for r in read_records(tmp_path / "folder")}
    export_hf(sessions, blobs, tmp_path / "all", Selection(include_flagged=True))
    table = pq.read_table(tmp_path / "all" / "data", columns=["episode_id", "flagged"]).to_pylist()
    assert {r["episode_id"]: r["flagged"] for r in table}[a[0].episode_id] is True and len(table) == 4
    assert "Flagged episodes are included (1)" in (tmp_path / "all" / "README.md").read_text()


def _files(out: Path) -> dict[str, tuple[int, int]]:
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (out / "data").glob("*.parquet")}


def test_an_interrupted_export_resumes_after_its_complete_shards(store: Store, tmp_path: Path) -> None:
    sessions, blobs, ingest = store.sessions, store.blobs, store.ingest
    a = _episodes(10)
    ingest.store_batch(a)
    out = tmp_path / "hf"
    with pytest.raises(Interrupted):
        export_hf(sessions, blobs, out, Selection(), shard_size=3, row_group_size=1, progress=stop_after(7))
    before = _files(out)
    assert sorted(before) == ["train-00000.parquet", "train-00001.parquet"]  # the third was half written

    done = export_hf(sessions, blobs, out, Selection(), shard_size=3, row_group_size=1)
    assert done.resumed == 2 and done.restarted is None and done.episodes == 10
    after = _files(out)
    assert {name: after[name] for name in before} == before  # kept, not rewritten
    ids = pq.read_table(out / "data", columns=["episode_id"])["episode_id"].to_pylist()
    assert sorted(ids) == sorted(e.episode_id for e in a)
    assert not [p for p in (out / "data").iterdir() if p.name.startswith(".")]

    # Run again later: the episodes stored since are added, nothing else is written.
    more = [make_episode(robot_id="r9", home_id="home-a", seed=50, episode_id=str(uuid.uuid4()))]
    ingest.store_batch(more)
    grown = export_hf(sessions, blobs, out, Selection(), shard_size=3, row_group_size=1)
    assert grown.episodes == 11 and grown.resumed == 4 and _files(out).items() >= after.items()
    assert "| r9 | 1 |" in (out / "README.md").read_text()

    # A curator's change makes the written shards wrong: the export starts over without the episode.
    curation.flag(sessions, [a[0].episode_id], by="ana", reason="blurred")
    redone = export_hf(sessions, blobs, out, Selection(), shard_size=3, row_group_size=1)
    assert redone.resumed == 0 and "flagged" in redone.restarted and redone.episodes == 10
    ids = pq.read_table(out / "data", columns=["episode_id"])["episode_id"].to_pylist()
    assert a[0].episode_id not in ids and len(ids) == 10

    # So does a home's withdrawn consent.
    with sessions.begin() as db:
        db.get(Home, "home-a").consent_withdrawn_at = 1.0
    gone = export_hf(sessions, blobs, out, Selection(), shard_size=3, row_group_size=1)
    assert gone.episodes == 0 and "consent" in gone.restarted
    assert not list((out / "data").glob("*.parquet"))


def test_an_export_refuses_a_folder_of_other_parquet_files(store: Store, tmp_path: Path) -> None:
    (tmp_path / "other" / "data").mkdir(parents=True)
    theirs = tmp_path / "other" / "data" / "theirs.parquet"
    pq.write_table(pa.table({"x": [1]}), theirs)
    with pytest.raises(ExportError, match="empty folder"):
        export_hf(store.sessions, store.blobs, tmp_path / "other", Selection())
    assert pq.read_table(theirs).to_pylist() == [{"x": 1}]


@pytest.mark.slow
def test_the_export_command_writes_and_resumes(store: Store, store_url: str, tmp_path: Path) -> None:
    store.ingest.store_batch(_episodes(5) + _episodes(2, home_id="home-b", first_seed=10))
    data = tmp_path / "coord"

    def fleet_export(*args: str) -> str:
        result = subprocess.run(
            [sys.executable, "-m", "fleet", "export", *args, "--data-dir", str(data), "--db", store_url],
            capture_output=True,
            text=True,
            env={"COLUMNS": "200", "PATH": "/usr/bin:/bin"},
        )
        assert result.returncode == 0, result.stdout + result.stderr
        return result.stdout

    out = tmp_path / "hf"
    hf = (str(out), "--format", "hf", "--shard-size", "2", "--home", "home-a", "--home", "home-b")
    assert f"exported 5 episodes of 1 homes to {out}: 3 shards;" in fleet_export(*hf)
    assert "3 shards, 3 kept from the earlier run;" in fleet_export(*hf)
    assert "exported 5 episodes to" in fleet_export(str(tmp_path / "folder"))
    assert len(read_records(tmp_path / "folder")) == 5
