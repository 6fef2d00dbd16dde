"""Merging stores: one store's export imported into another, by the receiving store's consent rules.

Two real stores (SQLite files); the exports are the real folder and HF exports; the last test runs
`fleet import` as an operator does.
"""

from __future__ import annotations

import operator
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session, sessionmaker
from support.episodes import make_episode

from fleet.protocol import Grasp
from fleet.protocol.messages import GroundTruth, encode_png
from fleet.store import curation
from fleet.store.blobs import BlobStore
from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.store.episodes import EpisodeStore
from fleet.store.errors import ImportSourceError
from fleet.store.export import Selection, export_folder, records
from fleet.store.hf_export import export_hf
from fleet.store.importer import import_export
from fleet.store.schema import CurationEvent, EpisodeRow, Home, RobotRow
from learner.data import load_depth

COLLECT_AND_TRAIN = ["collect", "train"]


class Site:
    """One coordinator's store: its database and blob folder."""

    def __init__(self, root: Path, url: str | None = None) -> None:
        self.root = root
        self.url = url or sqlite_url(root / "fleet.db")
        self.engine: Engine = open_engine(self.url)
        self.sessions: sessionmaker[Session] = session_factory(self.engine)
        self.blobs = BlobStore(root / "blobs")

    def home(self, home_id: str, scope: list[str] | None, withdrawn: bool = False) -> None:
        with self.sessions.begin() as db:
            db.add(
                Home(
                    home_id=home_id,
                    name=home_id,
                    created_at=0.0,
                    consent_by="O" if scope else None,
                    consent_at=1.0 if scope else None,
                    consent_scope=scope,
                    consent_withdrawn_at=2.0 if withdrawn else None,
                )
            )

    def rows(self) -> dict[str, dict]:
        with self.sessions() as db:
            return {e.episode_id: _fields(e) for e in db.scalars(select(EpisodeRow))}

    def close(self) -> None:
        self.blobs.close()
        self.engine.dispose()


def _fields(e: EpisodeRow) -> dict:
    return {c.name: getattr(e, c.name) for c in EpisodeRow.__table__.columns}


@pytest.fixture
def source(tmp_path: Path) -> Iterator[Site]:
    """Site A: homes a and b (both consent to training), episodes of every kind, curated."""
    site = Site(tmp_path / "a")
    site.home("home-a", COLLECT_AND_TRAIN)
    site.home("home-b", COLLECT_AND_TRAIN)
    episodes = [
        make_episode(
            robot_id=f"r{i % 2}",
            home_id="home-a" if i < 6 else "home-b",
            seed=i,
            success=i % 3 == 0,
            session_id=f"s{i % 2}",
            depth_png=encode_png(np.full((64, 64), 700 + i, np.uint16)) if i % 2 else None,
            ground_truth=GroundTruth(executed_u=10.0 + i, executed_v=20.0, patch_index=i % 9),
            grasp=Grasp(u=12.5, v=40.0, theta_deg=-30.0, angle_bin=6, world_xyz=(0.1, -0.2, 0.0)),
        )
        for i in range(8)
    ]
    # Another episode with the same image as the first: one blob for both.
    twin = make_episode(robot_id="r0", home_id="home-a", seed=0, episode_id=str(uuid.uuid4()))
    EpisodeStore(site.engine, site.blobs).store_batch([*episodes, twin])
    curation.relabel(site.sessions, episodes[1].episode_id, True, by="ana", reason="held")
    yield site
    site.close()


def _blob_files(site: Site) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in (site.root / "blobs").rglob("*") if p.is_file()}


def test_an_hf_export_merges_into_a_store_by_its_consent_once(
    source: Site, store_url: str, tmp_path: Path
) -> None:
    export_hf(source.sessions, source.blobs, tmp_path / "hf", Selection(), shard_size=4)
    site = Site(tmp_path / "b", store_url)  # on SQLite and on PostgreSQL
    site.home("home-a", ["collect"])  # consents to collection here
    site.home("home-b", None)  # no consent on record here
    report = import_export(site.sessions, site.blobs, tmp_path / "hf", by="ben", batch=3)
    a_rows = source.rows()
    home_a = {i for i, r in a_rows.items() if r["home_id"] == "home-a"}
    assert (report.source, report.stored, report.duplicates, report.corrupt) == ("hf", len(home_a), 0, 0)
    assert (
        report.refused == {"home-b": 2} and report.reasons["home-b"] == "home home-b has no consent on record"
    )

    merged = site.rows()
    assert set(merged) == home_a
    for episode_id, row in merged.items():
        assert row == a_rows[episode_id]  # every field, the curator's label and the robot's included
    assert len(_blob_files(site)) == len(home_a) - 1 + 3  # the twins share a blob; 3 depth images
    with site.sessions() as db:
        assert {r.robot_id for r in db.scalars(select(RobotRow))} == {"r0", "r1"}
        (event,) = db.scalars(select(CurationEvent))
        assert (event.action, event.by, event.success_before, event.success_after) == (
            "relabel",
            "ben",
            False,
            True,
        )

    blobs_before = _blob_files(site)
    again = import_export(site.sessions, site.blobs, tmp_path / "hf", by="ben")
    assert (again.stored, again.duplicates, again.refused) == (0, len(home_a), {"home-b": 2})
    assert site.rows() == merged and _blob_files(site) == blobs_before
    with site.sessions() as db:
        assert db.scalar(select(func.count()).select_from(CurationEvent)) == 1
    site.close()


def test_a_folder_export_imports_into_a_lab_and_trains_the_same(source: Site, tmp_path: Path) -> None:
    n = export_folder(source.sessions, source.blobs, tmp_path / "folder", Selection())
    lab = Site(tmp_path / "lab")
    lab.home("home-b", COLLECT_AND_TRAIN, withdrawn=True)  # withdrew here: refused even in a lab
    report = import_export(lab.sessions, lab.blobs, tmp_path / "folder", by="ben", require_consent=False)
    assert (report.source, report.stored, report.refused) == ("folder", n - 2, {"home-b": 2})
    assert report.reasons["home-b"] == "home home-b withdrew consent"
    with lab.sessions() as db:
        assert db.get(Home, "home-a") is not None  # registered, as ingest registers a lab's homes
        imported = db.scalars(select(EpisodeRow)).first()
        # What a folder export does not carry is unknown, not made up.
        assert (imported.battery_base, imported.theta_deg, imported.base_pose, imported.session_id) == (
            None,
            None,
            None,
            None,
        )
    # The learner sees the same episodes, labels and ground truth in both stores.
    by_id = operator.attrgetter("episode_id")
    ours = sorted(records(lab.sessions, require_consent=False), key=by_id)
    theirs = sorted(records(source.sessions, homes=["home-a"]), key=by_id)
    assert len(ours) == 7 and ours == theirs
    # Depth images travel with their episodes, for a model that judges grasps by depth.
    with_depth = [r for r in ours if r.depth_sha256 is not None]
    assert len(with_depth) == 3
    for r in with_depth:
        assert load_depth(lab.root / "blobs", r.depth_sha256).shape == (64, 64)
    lab.close()


def test_a_tampered_image_is_refused_as_corrupt(source: Site, tmp_path: Path) -> None:
    export_folder(source.sessions, source.blobs, tmp_path / "folder", Selection())
    victim = next((tmp_path / "folder" / "blobs").rglob("*"))
    while victim.is_dir():
        victim = next(victim.iterdir())
    victim.write_bytes(victim.read_bytes()[:-10])
    lab = Site(tmp_path / "lab")
    report = import_export(lab.sessions, lab.blobs, tmp_path / "folder", by="ben", require_consent=False)
    assert report.corrupt >= 1 and report.stored + report.corrupt == 9
    assert victim.name not in _blob_files(lab)
    with pytest.raises(ImportSourceError, match="no Fleet export"):
        import_export(lab.sessions, lab.blobs, tmp_path, by="ben")
    lab.close()


def test_the_import_command(source: Site, tmp_path: Path) -> None:
    export_hf(source.sessions, source.blobs, tmp_path / "hf", Selection())
    site = Site(tmp_path / "b")
    site.home("home-a", ["collect"])
    site.close()

    def fleet_import() -> str:
        result = subprocess.run(
            [sys.executable, "-m", "fleet", "import", str(tmp_path / "hf"), "--data-dir", str(site.root)],
            capture_output=True,
            text=True,
            env={"COLUMNS": "200", "PATH": "/usr/bin:/bin"},
        )
        assert result.returncode == 0, result.stdout + result.stderr
        return result.stdout

    first = fleet_import()
    assert "(hf export): 7 stored, 0 already here, 2 refused, 0 corrupt" in first
    assert "refused 2 of home home-b: home home-b is not registered here" in first
    assert "(hf export): 0 stored, 7 already here, 2 refused, 0 corrupt" in fleet_import()


def test_episodes_flagged_there_arrive_flagged_and_on_record(source: Site, tmp_path: Path) -> None:
    episode_id = next(i for i, r in source.rows().items() if r["home_id"] == "home-b")
    curation.flag(source.sessions, [episode_id], by="ana", reason="blurred")
    export_hf(source.sessions, source.blobs, tmp_path / "hf", Selection(include_flagged=True))
    lab = Site(tmp_path / "lab")
    assert (
        import_export(lab.sessions, lab.blobs, tmp_path / "hf", by="ben", require_consent=False).stored == 9
    )
    with lab.sessions() as db:
        assert db.get(EpisodeRow, episode_id).flagged is True
        events = {(e.episode_id, e.action, e.by) for e in db.scalars(select(CurationEvent))}
    assert (episode_id, "flag", "ben") in events and len(events) == 2  # and the relabel
    assert episode_id not in {r.episode_id for r in records(lab.sessions, require_consent=False)}
    lab.close()
