"""Curation on a real store: flags and relabels change what training sees, and every change is on record.

The store is real (SQLite, and PostgreSQL where installed); the commands run as `fleet` processes.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker
from support.episodes import make_episode

from fleet.admin.forget import forget_home
from fleet.store import curation
from fleet.store.blobs import BlobStore
from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.store.episodes import EpisodeStore
from fleet.store.errors import CurationError
from fleet.store.export import records
from fleet.store.queries import EpisodeFilter, find_episodes
from fleet.store.schema import CurationEvent, EpisodeRow, Home


def _home(
    sessions: sessionmaker[Session], home_id: str, scope: tuple[str, ...] = ("collect", "train")
) -> None:
    with sessions.begin() as db:
        db.add(
            Home(
                home_id=home_id,
                name=home_id,
                created_at=0.0,
                consent_by="An Owner" if scope else None,
                consent_at=1.0 if scope else None,
                consent_scope=list(scope) if scope else None,
            )
        )


def _stored(url: str, root: Path, n: int = 4, **overrides: object) -> tuple:
    """A store with n episodes of home-a (consent covers training), r0 and r1 alternating."""
    engine = open_engine(url)
    sessions = session_factory(engine)
    _home(sessions, "home-a")
    blobs = BlobStore(root / "blobs")
    episodes = [make_episode(robot_id=f"r{i % 2}", home_id="home-a", seed=i, **overrides) for i in range(n)]
    EpisodeStore(engine, blobs).store_batch(episodes)
    return engine, sessions, blobs, episodes


def test_flags_and_relabels_change_what_training_sees_and_are_recorded(
    store_url: str, tmp_path: Path
) -> None:
    engine, sessions, blobs, eps = _stored(store_url, tmp_path)
    ids = [e.episode_id for e in eps]
    assert {r.episode_id for r in records(sessions)} == set(ids)

    changes = curation.flag(sessions, [ids[0], ids[1]], by="ana", reason="camera fogged")
    assert [c.changed for c in changes] == [True, True]
    assert {r.episode_id for r in records(sessions)} == set(ids[2:])
    assert {r.episode_id for r in records(sessions, include_flagged=True)} == set(ids)
    # Flagging again changes nothing and records nothing.
    assert [c.changed for c in curation.flag(sessions, [ids[0]], by="ana", reason="again")] == [False]
    (event,) = curation.history(sessions, ids[0])
    assert (event.action, event.by, event.reason) == ("flag", "ana", "camera fogged") and event.at > 0

    curation.unflag(sessions, [ids[1]], by="ben", reason="the fog was on another day")
    assert {r.episode_id for r in records(sessions)} == set(ids[1:])
    assert [e.action for e in curation.history(sessions, ids[1])] == ["flag", "unflag"]

    # A relabel trains on the curator's label and keeps the robot's.
    assert curation.relabel(sessions, ids[2], True, by="ana", reason="lifted; the sensor missed it").changed
    assert curation.relabel(sessions, ids[2], False, by="ben", reason="it fell at once").changed
    assert curation.relabel(sessions, ids[2], True, by="ana", reason="video shows it held").changed
    assert not curation.relabel(sessions, ids[2], True, by="ana", reason="same").changed
    trained = {r.episode_id: r.success for r in records(sessions)}
    assert trained[ids[2]] is True and trained[ids[3]] is False
    with sessions() as db:
        relabelled = db.get(EpisodeRow, ids[2])
        assert relabelled.success is True and relabelled.original_success is False  # the robot's, kept
    log = [(e.by, e.success_before, e.success_after) for e in curation.history(sessions, ids[2])]
    assert log == [("ana", False, True), ("ben", True, False), ("ana", False, True)]
    blobs.close()
    engine.dispose()


def test_a_bad_id_or_no_reason_changes_nothing(tmp_path: Path) -> None:
    engine, sessions, blobs, eps = _stored(sqlite_url(tmp_path / "fleet.db"), tmp_path)
    good = eps[0].episode_id
    with pytest.raises(CurationError) as refused:
        curation.flag(sessions, [good, "ffffffff-no-such-episode"], by="ana", reason="typo")
    assert refused.value.unknown == ("ffffffff-no-such-episode",)
    # The test episodes' ids share their first characters: a short start names several.
    with pytest.raises(CurationError) as ambiguous:
        curation.relabel(sessions, good[:8], True, by="ana", reason="ambiguous")
    assert ambiguous.value.ambiguous == (good[:8],)
    with pytest.raises(CurationError, match="reason"):
        curation.flag(sessions, [good], by="ana", reason="  ")
    with sessions() as db:
        assert not db.scalars(select(EpisodeRow).where(EpisodeRow.flagged)).all()
        assert not db.scalars(select(CurationEvent)).all()
    # A unique start is enough.
    (change,) = curation.flag(sessions, [good[:30]], by="ana", reason="by its start")
    assert change.episode_id == good
    blobs.close()
    engine.dispose()


def test_listing_filters_by_robot_label_flag_and_time(tmp_path: Path) -> None:
    engine, sessions, blobs, eps = _stored(sqlite_url(tmp_path / "fleet.db"), tmp_path, n=6)
    ids = [e.episode_id for e in eps]
    curation.flag(sessions, [ids[0]], by="ana", reason="x")
    curation.relabel(sessions, ids[1], True, by="ana", reason="y")
    total, rows = find_episodes(sessions, EpisodeFilter(robot_id="r1"))
    assert total == 3 and {r.episode_id for r in rows} == {ids[1], ids[3], ids[5]}
    assert [r.episode_id for r in find_episodes(sessions, EpisodeFilter(flagged=True))[1]] == [ids[0]]
    assert [r.episode_id for r in find_episodes(sessions, EpisodeFilter(success=True))[1]] == [ids[1]]
    assert find_episodes(sessions, EpisodeFilter(since=4e9))[0] == 0
    total, rows = find_episodes(sessions, EpisodeFilter(), limit=2)
    assert total == 6 and len(rows) == 2
    blobs.close()
    engine.dispose()


def test_forgetting_a_home_deletes_its_curation_records(tmp_path: Path) -> None:
    engine, sessions, blobs, eps = _stored(sqlite_url(tmp_path / "fleet.db"), tmp_path)
    curation.flag(sessions, [eps[0].episode_id], by="ana", reason="owner's face in view")
    forget_home(sessions, blobs, "home-a", by="operator")
    with sessions() as db:
        assert not db.scalars(select(CurationEvent)).all() and not db.scalars(select(EpisodeRow)).all()
    blobs.close()
    engine.dispose()


def _fleet(*args: str, cwd: Path, ok: bool = True) -> subprocess.CompletedProcess:
    result = subprocess.run(
        [sys.executable, "-m", "fleet", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={"COLUMNS": "200", "PATH": "/usr/bin:/bin"},
    )
    assert (result.returncode == 0) == ok, result.stdout + result.stderr
    return result


@pytest.mark.slow
def test_the_episodes_commands(tmp_path: Path) -> None:
    data = tmp_path / "coord"
    engine, sessions, blobs, eps = _stored(sqlite_url(data / "fleet.db"), data, n=3)
    engine.dispose()
    ids = [e.episode_id for e in eps]
    d = ("--data-dir", str(data))

    out = _fleet(
        "episodes", "flag", ids[0], ids[1], "--reason", "lens smudged", "--by", "ana", *d, cwd=tmp_path
    )
    assert f"{ids[0]}: flagged" in out.stdout and f"{ids[1]}: flagged" in out.stdout
    out = _fleet("episodes", "unflag", ids[1], "--reason", "it was fine", *d, cwd=tmp_path).stdout
    assert f"{ids[1]}: unflagged" in out
    out = _fleet(
        "episodes", "relabel", ids[2], "--success", "--reason", "held", "--by", "ben", *d, cwd=tmp_path
    )
    assert f"{ids[2]}: relabelled success" in out.stdout

    listed = _fleet("episodes", "list", "--flagged", *d, cwd=tmp_path).stdout
    assert "1 of 1 episodes" in listed and ids[0] in listed and ids[1] not in listed
    listed = _fleet("episodes", "list", "--success", "--robot", "r0", *d, cwd=tmp_path).stdout
    assert "1 of 1 episodes" in listed and ids[2] in listed and "relabelled; was failure" in listed

    image = tmp_path / "seen.png"
    shown = _fleet("episodes", "show", ids[2], "--image", str(image), *d, cwd=tmp_path).stdout
    assert image.read_bytes() == eps[2].image_png
    assert f"image saved to: {image}" in shown and "label: success (relabelled; was failure)" in shown
    assert "relabel (failure -> success) by ben: held" in shown
    _fleet("episodes", "show", ids[0], *d, cwd=tmp_path)  # default: episode-<id>.png where it runs
    assert (tmp_path / f"episode-{ids[0]}.png").read_bytes() == eps[0].image_png

    refused = _fleet("episodes", "flag", "no-such-id", "--reason", "x", *d, cwd=tmp_path, ok=False)
    assert "no episode no-such-id" in refused.stderr
    blobs.close()
