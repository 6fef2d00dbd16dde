"""Administration on a real store: fleet files, consent at ingest, forgetting a home, retention.

Episodes arrive through a real coordinator over Zenoh on loopback; the commands run as `fleet`
processes, as an operator runs them.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from sqlalchemy import func, select
from support.episodes import make_episode

from fleet.admin import fleet_file, roster
from fleet.admin.errors import FleetFileError
from fleet.admin.forget import apply_retention
from fleet.coordinator.errors import RegistryError
from fleet.coordinator.model_registry import ModelRegistry
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.protocol import Ack, AckStatus, Keys, decode, encode
from fleet.protocol.session import zenoh_config
from fleet.store.blobs import BlobStore
from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.store.episodes import EpisodeStore
from fleet.store.export import records
from fleet.store.schema import CollectionSession, EpisodeRow, ForgetRecord, Home, RobotRow
from learner.config import ModelConfig
from learner.networks import RobustGrasp
from learner.weights import save
from sim_fleet.config import load_fleet

FLEET = """
[fleet]
seed = 3                      # the simulator's key: ignored by `fleet apply`

[[homes]]
id = "home-a"
name = "Flat A"
timezone = "Europe/Paris"
hours = ["mon-fri 09:00-17:00"]
consent = { by = "A. Owner", at = 2026-01-01T00:00:00Z, scope = ["collect", "train"] }

[[homes]]
id = "home-b"
name = "House B"
consent = { by = "B. Owner", at = 2026-01-01T00:00:00Z }

[[homes]]
id = "home-c"
name = "Flat C, no consent yet"

[[robots]]
id = "r1"
home = "home-a"
hardware = "LoCoBot"
bias = { offset_m = [0.03, 0.0] }   # the simulator's key

[[robots]]
id = "r2"
home = "home-b"
"""


def _fleet(tmp_path: Path, text: str = FLEET) -> Path:
    path = tmp_path / "fleet.toml"
    path.write_text(text)
    return path


def _run(*args: str) -> str:
    result = subprocess.run(
        [sys.executable, "-m", "fleet", *args],
        capture_output=True,
        text=True,
        env={"COLUMNS": "200", "PATH": "/usr/bin:/bin"},
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


@pytest.mark.slow
def test_applying_a_fleet_file_is_idempotent_and_a_change_is_applied_as_the_diff(tmp_path: Path) -> None:
    data = tmp_path / "coord"
    first = _run("apply", str(_fleet(tmp_path)), "--data-dir", str(data))
    assert "5 changes" in first and "home home-a: added" in first
    assert "0 changes" in _run("apply", str(_fleet(tmp_path)), "--data-dir", str(data))
    changed = FLEET.replace('name = "House B"', 'name = "House B (renovated)"').replace(
        'hardware = "LoCoBot"', 'hardware = "LoCoBot v2"'
    )
    out = _run("apply", str(_fleet(tmp_path, changed)), "--data-dir", str(data))
    assert (
        "2 changes" in out and "home home-b: changed (name)" in out and "robot r1: changed (hardware)" in out
    )
    sessions = session_factory(open_engine(sqlite_url(data / "fleet.db")))
    with sessions() as db:
        a = db.get(Home, "home-a")
        assert (
            a.hours == [[d, 9.0, 17.0] for d in range(5)]
            and a.timezone == "Europe/Paris"
            and a.consent_by == "A. Owner"
        )
        assert db.get(RobotRow, "r1").hardware == "LoCoBot v2" and db.get(RobotRow, "r2").home_id == "home-b"
        assert db.get(Home, "home-c").consent_at is None
    assert "0 changes" in _run("apply", str(_fleet(tmp_path, changed)), "--data-dir", str(data))
    # A withdrawal stands when the file that recorded the consent is applied again.
    _run("homes", "edit", "home-a", "--withdraw-consent", "--data-dir", str(data))
    again = _run("apply", str(_fleet(tmp_path, changed)), "--data-dir", str(data))
    assert "0 changes" in again and "home home-a's consent was withdrawn" in again, again
    assert "home-b's consent" not in again
    with sessions() as db:
        assert db.get(Home, "home-a").consent_withdrawn_at is not None
    # The simulator reads the same file, with its own keys.
    sim = load_fleet(_fleet(tmp_path, changed))
    assert sim.seed == 3 and sim.robot("r1").bias.offset_m == (0.03, 0.0) and sim.robot("r2").home == "home-b"


@pytest.mark.parametrize(
    "bad, why",
    [
        ('[[homes]]\nid = "h"\nhours = ["weekdays 9-5"]', "opening hours"),
        ('[[homes]]\nid = "h"\ntimezone = "Mars/Olympus"', "time zone"),
        ('[[homes]]\nid = "h"\nconsent = { by = "x" }', "consent needs"),
        ('[[homes]]\nid = "h"\nconsent = { by = "x", at = 2026-01-01, scope = ["sell"] }', "scope"),
        ('[[robots]]\nid = "r"\nhome = "nowhere"', "does not declare"),
    ],
)
def test_a_bad_fleet_file_is_refused_with_the_reason(bad: str, why: str) -> None:
    with pytest.raises(FleetFileError, match=why):
        fleet_file.parse(bad)


def _deliver(client: zenoh.Session, robot: str, home: str, seed: int) -> Ack:
    [reply] = list(
        client.get(
            Keys().episodes(robot), payload=encode(make_episode(robot, home_id=home, seed=seed)), timeout=10.0
        )
    )
    return decode(Ack, reply.ok.payload.to_bytes())


def test_episodes_from_a_home_without_consent_are_refused_with_the_reason(
    tmp_path: Path, endpoint: str
) -> None:
    data = tmp_path / "coord"
    _run("apply", str(_fleet(tmp_path)), "--data-dir", str(data))
    with (
        Coordinator(CoordinatorConfig(data_dir=data, listen=[endpoint])) as c,
        zenoh.open(zenoh_config("client", connect=[endpoint])) as client,
    ):
        assert _deliver(client, "r2", "home-b", 1).status is AckStatus.STORED
        no_record = _deliver(client, "r3", "home-c", 2)
        assert (
            no_record.status is AckStatus.REJECTED
            and no_record.reason == "no_consent: home home-c has no consent on record"
        )
        unknown = _deliver(client, "r4", "home-x", 3)
        assert unknown.status is AckStatus.REJECTED and "home-x is not registered" in unknown.reason
        _run("homes", "edit", "home-b", "--withdraw-consent", "--data-dir", str(data))
        withdrawn = _deliver(client, "r2", "home-b", 4)
        assert (
            withdrawn.status is AckStatus.REJECTED
            and withdrawn.reason == "no_consent: home home-b withdrew consent"
        )
        assert c.decoder.rejected.snapshot()["no_consent"] == 3
        with c.db() as db:
            assert db.scalar(select(func.count()).select_from(EpisodeRow)) == 1


def _store_some(data: Path, endpoint: str, per_home: int) -> None:
    with (
        Coordinator(CoordinatorConfig(data_dir=data, listen=[endpoint])),
        zenoh.open(zenoh_config("client", connect=[endpoint])) as client,
    ):
        for i in range(per_home):
            assert _deliver(client, "r1", "home-a", 100 + i).status is AckStatus.STORED
            assert _deliver(client, "r2", "home-b", 200 + i).status is AckStatus.STORED


@pytest.mark.slow
def test_forgetting_a_home_removes_its_blobs_and_rows_and_the_next_training_excludes_it(
    tmp_path: Path, endpoint: str
) -> None:
    data = tmp_path / "coord"
    _run("apply", str(_fleet(tmp_path)), "--data-dir", str(data))
    _store_some(data, endpoint, per_home=6)
    sessions = session_factory(open_engine(sqlite_url(data / "fleet.db")))
    with sessions.begin() as db:
        db.add(
            CollectionSession(
                session_id="s-a",
                robot_id="r1",
                home_id="home-a",
                status="ended",
                starts_at=0,
                ends_at=1,
                target_grasps=6,
                created_at=0,
            )
        )
    with sessions() as db:
        blobs_a = {
            e.image_sha256 for e in db.scalars(select(EpisodeRow).where(EpisodeRow.home_id == "home-a"))
        }
        blobs_b = {
            e.image_sha256 for e in db.scalars(select(EpisodeRow).where(EpisodeRow.home_id == "home-b"))
        }
    store = BlobStore(data / "blobs")
    assert len(blobs_a) == 6 and all(store.has(s) for s in blobs_a | blobs_b)
    # A model trained on both homes, promoted; one trained on home-b only.
    models = ModelRegistry(sessions)
    both = save(
        RobustGrasp(ModelConfig(robot_ids=["r1", "r2"])),
        data / "models",
        "v1",
        dataset={"homes": ["home-a", "home-b"]},
    )
    beats_a_constant = {
        "heldout_logloss": 0.55,
        "heldout_base_logloss": 0.62,
        "heldout_auc": 0.74,
        "heldout_auc_lo": 0.70,
        "heldout_auc_hi": 0.78,
        # Above the untrained network its training started from, too (fleet/coordinator/model_registry.py).
        "untrained_heldout_auc": 0.5,
        "heldout_auc_vs_untrained": 0.24,
        "heldout_auc_vs_untrained_lo": 0.19,
        "heldout_n": 400.0,
    }
    only_b = save(
        RobustGrasp(ModelConfig(robot_ids=["r2"])),
        data / "models",
        "v2",
        dataset={"homes": ["home-b"]},
        metrics=beats_a_constant,
    )
    no_better = save(
        RobustGrasp(ModelConfig(robot_ids=["r2"])),
        data / "models",
        "v3",
        dataset={"homes": ["home-b"]},
        metrics=beats_a_constant | {"heldout_logloss": 0.63},
    )
    models.register(both)
    models.register(only_b)
    models.register(no_better)
    models.promote("v1")

    out = _run(
        "homes",
        "forget",
        "home-a",
        "--yes",
        "--by",
        "the operator",
        "--note",
        "owner asked",
        "--data-dir",
        str(data),
    )
    assert "6 episodes and 6 images" in out and "v1" in out and "v2" not in out.split("tainted")[1]
    assert not any(store.has(s) for s in blobs_a), "every image of the home is gone from disk"
    assert all(store.has(s) for s in blobs_b), "the other home's images are intact"
    with sessions() as db:
        assert (
            db.scalar(select(func.count()).select_from(EpisodeRow).where(EpisodeRow.home_id == "home-a")) == 0
        )
        assert (
            db.scalar(select(func.count()).select_from(EpisodeRow).where(EpisodeRow.home_id == "home-b")) == 6
        )
        assert db.get(CollectionSession, "s-a") is None
        [record] = list(db.scalars(select(ForgetRecord)))
        assert (
            record.home_id,
            record.requested_by,
            record.episodes_deleted,
            record.blobs_deleted,
            record.models_tainted,
        ) == ("home-a", "the operator", 6, 6, ["v1"])
        assert db.get(Home, "home-a").consent_withdrawn_at is not None
    # The next training sees home-b only; the tainted model is never promoted again.
    assert {r.home_id for r in records(sessions)} == {"home-b"}
    with pytest.raises(RegistryError, match="tainted"):
        models.promote("v1")
    # A replacement must still beat a constant: one whose log-loss is above the base rate's is
    # refused, and the tainted model stays current until one that does replaces it.
    verdict = models.judge("v3", margin=0.0)
    assert not verdict.promoted and "base-rate" in verdict.reason and models.current().version == "v1"
    assert models.judge("v2", margin=0.0).promoted and models.current().version == "v2"
    assert "tainted" in _run("models", "list", "--data-dir", str(data))
    # An export follows the same rules, and the home's episodes still in an outbox are refused.
    _run("export", str(tmp_path / "export"), "--data-dir", str(data))
    assert "home-a" not in (tmp_path / "export" / "episodes.jsonl").read_text()
    with (
        Coordinator(CoordinatorConfig(data_dir=data, listen=[endpoint])),
        zenoh.open(zenoh_config("client", connect=[endpoint])) as client,
    ):
        assert _deliver(client, "r1", "home-a", 999).status is AckStatus.REJECTED


def test_retention_deletes_old_episodes_and_only_those(tmp_path: Path, endpoint: str) -> None:
    data = tmp_path / "coord"
    _run(
        "apply",
        str(_fleet(tmp_path, FLEET.replace('name = "Flat A"', 'name = "Flat A"\nretention_days = 30'))),
        "--data-dir",
        str(data),
    )
    _store_some(data, endpoint, per_home=4)
    sessions = session_factory(open_engine(sqlite_url(data / "fleet.db")))
    old_ids = []
    with sessions.begin() as db:
        for e in list(
            db.scalars(
                select(EpisodeRow)
                .where(EpisodeRow.home_id.in_(["home-a", "home-b"]))
                .order_by(EpisodeRow.episode_id)
            )
        )[::2]:
            e.received_at = time.time() - 40 * 86400  # received 40 days ago
            old_ids.append((e.episode_id, e.home_id, e.image_sha256))
    store = BlobStore(data / "blobs")
    done = apply_retention(sessions, store)
    old_a = [(i, s) for i, h, s in old_ids if h == "home-a"]
    assert set(done) == {"home-a"} and done["home-a"].episodes == len(old_a) > 0
    with sessions() as db:
        left = {e.episode_id: e.home_id for e in db.scalars(select(EpisodeRow))}
    assert not any(i in left for i, _ in old_a), "home-a's old episodes are gone"
    assert not any(store.has(s) for _, s in old_a)
    assert sum(h == "home-a" for h in left.values()) == 4 - len(old_a), "home-a's recent ones stay"
    assert sum(h == "home-b" for h in left.values()) == 4, "home-b keeps everything: no retention there"


@pytest.mark.slow
def test_the_admin_commands(tmp_path: Path) -> None:
    data = tmp_path / "coord"
    args = ["--data-dir", str(data)]
    _run(
        "homes",
        "add",
        "h1",
        "--name",
        "Flat 1",
        "--timezone",
        "Asia/Tokyo",
        "--hours",
        "sat-sun 10:00-16:00",
        "--consent-by",
        "K. Owner",
        "--consent-scope",
        "collect",
        *args,
    )
    _run("robots", "add", "r9", "--home", "h1", "--hardware", "arm + base", *args)
    listing = _run("homes", "list", *args)
    assert "h1" in listing and "Flat 1" in listing and "sat 10:00-16:00" in listing
    shown = _run("homes", "show", "h1", *args)
    assert "K. Owner" in shown and "does not cover 'train'" in shown
    assert "r9" in _run("robots", "list", *args) and "arm + base" in _run("robots", "show", "r9", *args)
    _run("robots", "retire", "r9", *args)
    assert "retired" in _run("robots", "show", "r9", *args)
    _run("homes", "remove", "h1", *args)
    assert "h1" not in _run("homes", "list", *args)
    registry_sessions = session_factory(open_engine(sqlite_url(data / "fleet.db")))
    assert roster.apply(
        registry_sessions, fleet_file.parse('[[homes]]\nid = "h2"'), dry_run=True
    ) and "h2" not in _run("homes", "list", *args)


def test_status_and_homes_list_count_a_homes_robots_alike(tmp_path: Path) -> None:
    """Robots per home: the registered robots in service, in `fleet status` as in `fleet homes
    list` (status counted the robots that ever collected there, and the two disagreed)."""
    from fleet.store.queries import fleet_overview

    engine = open_engine(sqlite_url(tmp_path / "fleet.db"))
    sessions = session_factory(engine)
    roster.apply(sessions, roster.simulated_fleet({f"r{i}": "home-a" for i in range(1, 5)}))
    EpisodeStore(engine, BlobStore(tmp_path / "blobs"), require_consent=True).store_batch(
        [make_episode("r1", home_id="home-a", seed=1), make_episode("r3", home_id="home-a", seed=3)]
    )
    with sessions.begin() as db:
        db.get(RobotRow, "r3").status = "retired"
    overview = {h.home_id: h.robots for h in fleet_overview(sessions).homes}
    engine.dispose()
    listed = subprocess.run(
        [sys.executable, "-m", "fleet", "homes", "list", "--data-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
        env={"COLUMNS": "200", "PATH": ""},
        check=True,
    ).stdout
    row = next(line for line in listed.splitlines() if "home-a" in line)
    # r1 collected, r2 and r4 not yet, r3 collected and was retired: three in service.
    assert overview == {"home-a": 3} and " 3 " in row.split("│")[6], row


def test_answering_no_to_forget_deletes_nothing_and_says_so(tmp_path: Path) -> None:
    engine = open_engine(sqlite_url(tmp_path / "fleet.db"))
    roster.apply(session_factory(engine), roster.simulated_fleet({"r1": "home-a"}))
    EpisodeStore(engine, BlobStore(tmp_path / "blobs"), require_consent=True).store_batch(
        [make_episode("r1", home_id="home-a", seed=1)]
    )
    no = subprocess.run(
        [sys.executable, "-m", "fleet", "homes", "forget", "home-a", "--data-dir", str(tmp_path)],
        input="n\n",
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert no.returncode == 1 and "nothing deleted" in no.stdout and "Aborted" not in no.stdout + no.stderr
    with session_factory(engine)() as db:
        assert db.scalar(select(func.count()).select_from(EpisodeRow)) == 1
    engine.dispose()
