"""The canary's state machine on a real store (SQLite; PostgreSQL too where tests/support/pg_server.py can
run one): what the gate sends to a canary, how a canary starts (its robots, its signed record),
goes on after a restart, promotes or rolls back, is fenced by the control lease, and ends when its
model or the current one changes by other hands; and the demo's report of it."""

from __future__ import annotations

import time
import uuid
from pathlib import Path

import pytest
from sqlalchemy import select

from fleet.coordinator.canary import CanaryConfig
from fleet.coordinator.canary_rollout import CanaryRollout, read_canary
from fleet.coordinator.model_registry import ModelRegistry
from fleet.protocol.signing import ModelSigner, ModelVerifier
from fleet.security.credentials import FleetCA
from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.store.errors import LeaseLost
from fleet.store.leases import LeaseKeeper
from fleet.store.schema import Canary, EpisodeRow, Model, RobotRow
from learner.config import ModelConfig
from learner.networks import RobustGrasp
from learner.weights import save

ROBOTS = {"r1": "home-a", "r2": "home-a", "r3": "home-b", "r4": "home-b"}
CONFIG = CanaryConfig(share=0.5, min_grasps=30, max_grasps=90, every_s=0.0)


def _model(
    folder: Path, version: str, baseline: float | None = None, known: tuple[str, ...] = ("r1", "r3")
) -> Path:
    metrics = {
        "heldout_logloss": 0.5,
        "heldout_base_logloss": 0.69,
        "heldout_auc": 0.8,
        "heldout_auc_lo": 0.75,
        "heldout_auc_hi": 0.85,
        # Above the untrained network its training started from, too (fleet/coordinator/model_registry.py).
        "untrained_heldout_auc": 0.5,
        "heldout_auc_vs_untrained": 0.3,
        "heldout_auc_vs_untrained_lo": 0.25,
        "heldout_n": 500.0,
    }
    if baseline is not None:
        metrics["baseline_heldout_logloss"] = baseline
    return save(RobustGrasp(ModelConfig(robot_ids=list(known))), folder, version, metrics=metrics)


class Fleet:
    """A store with four online robots in two homes, v1 promoted and grasped with, v2 in canary."""

    def __init__(self, tmp_path: Path, signer: ModelSigner | None = None, url: str | None = None) -> None:
        self.engine = open_engine(url or sqlite_url(tmp_path / "fleet.db"))
        self.sessions = session_factory(self.engine)
        self.registry = ModelRegistry(self.sessions, signer=signer)
        self.events: list[tuple[str, dict]] = []
        with self.sessions.begin() as db:
            for robot, home in ROBOTS.items():
                db.add(
                    RobotRow(robot_id=robot, home_id=home, online=True, state="collecting", first_seen=0.0)
                )
        self.registry.register(_model(tmp_path / "models", "v1"))
        assert self.registry.judge("v1", 0.0, canary=True).promoted, "the first model: no canary"
        for robot in ROBOTS:
            self.grasps(robot, "v1", 200, 60)
        self.registry.register(_model(tmp_path / "models", "v2", baseline=0.6))

    def rollout(self, **kwargs: object) -> CanaryRollout:
        return CanaryRollout(
            self.sessions, self.registry, CONFIG, on_event=lambda k, d: self.events.append((k, d)), **kwargs
        )

    def grasps(self, robot: str, version: str, n: int, successes: int) -> None:
        with self.sessions.begin() as db:
            for i in range(n):
                db.add(
                    EpisodeRow(
                        episode_id=str(uuid.uuid4()),
                        robot_id=robot,
                        home_id=ROBOTS[robot],
                        model_version=version,
                        time=0.0,
                        received_at=time.time(),
                        image_sha256="0" * 64,
                        image_width=64,
                        image_height=64,
                        u=1.0,
                        v=1.0,
                        theta_deg=0.0,
                        angle_bin=9,
                        success=i < successes,
                        battery_base=1.0,
                        battery_computer=1.0,
                        base_pose=[0.0, 0.0, 0.0],
                    )
                )

    def canary(self) -> Canary:
        with self.sessions() as db:
            return db.get(Canary, "v2")

    def kinds(self) -> list[str]:
        return [k for k, _ in self.events]


@pytest.fixture
def signing(tmp_path: Path) -> tuple[ModelSigner, ModelVerifier]:
    ca = FleetCA(tmp_path / "creds")
    ca.init(["127.0.0.1"])
    return ModelSigner(ca.signing_key), ModelVerifier(ca.signing_public)


def test_the_gate_sends_a_replacement_to_a_canary_but_not_an_urgent_one(tmp_path: Path) -> None:
    fleet = Fleet(tmp_path)
    verdict = fleet.registry.judge("v2", 0.0, canary=True)
    assert verdict.canary and not verdict.promoted and fleet.registry.get("v2").status == "canary"
    assert fleet.registry.current().version == "v1"
    # The current model is tainted (its home forgotten): its replacement must go into service at once.
    with fleet.sessions.begin() as db:
        db.get(Model, "v1").tainted = True
    fleet.registry.register(_model(tmp_path / "models", "v3", baseline=0.6))
    assert fleet.registry.judge("v3", 0.0, canary=True).promoted
    fleet.engine.dispose()


def test_a_canary_starts_signed_for_its_robots_goes_on_after_a_restart_and_promotes(
    tmp_path: Path, signing: tuple[ModelSigner, ModelVerifier], store_url: str
) -> None:
    signer, verifier = signing
    fleet = Fleet(tmp_path, signer, store_url)
    fleet.registry.judge("v2", 0.0, canary=True)
    fleet.rollout().tick()
    canary = fleet.canary()
    assert canary.status == "running" and canary.base_version == "v1" and len(canary.robots) == 2
    # Spread: one robot v1's noise network knows (r1, r3) and one it does not, one per home.
    assert {r in ("r1", "r3") for r in canary.robots} == {True, False}
    assert {ROBOTS[r] for r in canary.robots} == {"home-a", "home-b"}
    v1, v2 = fleet.registry.get("v1"), fleet.registry.get("v2")
    assert (v2.promotion_kind, v2.promotion_seq) == ("canary", v1.promotion_seq + 1)
    verifier.verify_canary(v2.promotion_signature, "v2", v2.sha256, v2.promotion_seq, canary.robots)
    assert fleet.kinds() == ["canary_started"] and fleet.events[0][1]["robots"] == canary.robots

    others = [r for r in ROBOTS if r not in canary.robots]
    for r in canary.robots:
        fleet.grasps(r, "v2", 20, 8)
    for r in others:
        fleet.grasps(r, "v1", 20, 6)
    fleet.rollout().tick()  # 40 grasps, 40% against 30%: the first look, taken, decides nothing
    assert fleet.canary().looks == 1 and fleet.canary().status == "running"
    # A restarted coordinator: a new rollout on the same store goes on with the same canary.
    restarted = fleet.rollout()
    for r in canary.robots:
        fleet.grasps(r, "v2", 20, 18)
    for r in others:
        fleet.grasps(r, "v1", 20, 6)
    restarted.tick()
    done = fleet.canary()
    assert done.status == "promoted" and done.looks == 2 and done.robots == canary.robots, done.reason
    current = fleet.registry.current()
    assert current.version == "v2" and current.promotion_seq == v2.promotion_seq + 1
    assert current.note.startswith("canary on ") and "shown better" in current.note
    assert fleet.kinds() == ["canary_started", "canary_promoted", "model_promoted"]
    assert fleet.events[1][1]["figures"]["candidate"] == {"successes": 52, "trials": 80}
    with fleet.sessions() as db:
        state = read_canary(db)
    assert state.status == "promoted" and state.figures.candidate.trials == 80
    fleet.engine.dispose()


def test_a_worse_canary_is_rolled_back_and_the_current_record_issued_again_above_it(
    tmp_path: Path, signing: tuple[ModelSigner, ModelVerifier], store_url: str
) -> None:
    signer, verifier = signing
    fleet = Fleet(tmp_path, signer, store_url)
    promoted_at = fleet.registry.get("v1").promoted_at
    fleet.registry.judge("v2", 0.0, canary=True)
    fleet.rollout().tick()
    canary = fleet.canary()
    for r in canary.robots:
        fleet.grasps(r, "v2", 20, 1)
    fleet.rollout().tick()
    assert fleet.canary().status == "rolled_back" and fleet.canary().reason.startswith("shown worse")
    v1, v2 = fleet.registry.get("v1"), fleet.registry.get("v2")
    assert v2.status == "rejected" and v2.note.startswith("canary rolled back: shown worse")
    assert v1.status == "promoted" and v1.promoted_at == promoted_at, "still current, as it was"
    assert (v1.promotion_kind, v1.promotion_seq) == ("rollback", v2.promotion_seq + 1)
    verifier.verify_promotion(v1.promotion_signature, "v1", v1.sha256, v1.promotion_seq, "rollback")
    assert fleet.kinds() == ["canary_started", "canary_rolled_back"]
    assert "vs the same robots before" in fleet.events[1][1]["summary"]
    fleet.engine.dispose()


def test_a_rollout_that_lost_the_control_lease_records_nothing(tmp_path: Path, store_url: str) -> None:
    fleet = Fleet(tmp_path, url=store_url)
    fleet.registry.judge("v2", 0.0, canary=True)
    ours, theirs = (LeaseKeeper(fleet.sessions, "control", h, ttl_s=30.0) for h in ("us", "them"))
    assert theirs.acquire() and not ours.acquire()
    with pytest.raises(LeaseLost):
        fleet.rollout(fence=ours.fence).tick()
    assert fleet.canary() is None and fleet.registry.get("v2").promotion_seq is None
    assert fleet.events == []
    fleet.engine.dispose()


def test_only_the_newest_waiting_model_is_canaried_and_a_change_of_current_model_ends_it(
    tmp_path: Path,
) -> None:
    fleet = Fleet(tmp_path)
    fleet.registry.judge("v2", 0.0, canary=True)
    fleet.registry.register(_model(tmp_path / "models", "v3", baseline=0.6))
    fleet.registry.judge("v3", 0.0, canary=True)
    rollout = fleet.rollout()
    rollout.tick()
    with fleet.sessions() as db:
        assert [c.version for c in db.scalars(select(Canary))] == ["v3"]
    assert (
        fleet.registry.get("v2").status == "rejected" and "superseded by v3" in fleet.registry.get("v2").note
    )
    assert rollout.pending()
    fleet.registry.promote("v2", note="by command")  # an operator: the canary's base is no longer current
    rollout.tick()
    with fleet.sessions() as db:
        ended = db.get(Canary, "v3")
    assert ended.status == "rolled_back" and "changed from v1 to v2" in ended.reason
    assert fleet.registry.get("v3").status == "rejected" and not rollout.pending()
    assert fleet.kinds() == ["canary_started", "canary_rolled_back"]
    fleet.engine.dispose()


def test_the_demo_waits_for_a_canary_and_reports_its_decision(tmp_path: Path) -> None:
    from rich.console import Console

    from fleet.demo import DemoConfig, _done, render, snapshot

    fleet = Fleet(tmp_path)
    fleet.registry.judge("v2", 0.0, canary=True)
    config = DemoConfig(trainings=2, episodes_per_model=10)
    assert not _done(snapshot(fleet.sessions), config, list(ROBOTS)), "v2 is in canary"
    rollout = fleet.rollout()
    rollout.tick()
    for r in fleet.canary().robots:
        fleet.grasps(r, "v2", 20, 18)
    for r in ROBOTS:
        fleet.grasps(r, "v1", 20, 6)
    rollout.tick()
    snap = snapshot(fleet.sessions)
    assert [(c[0], c[2]) for c in snap.canaries] == [("v2", "promoted")]
    console = Console(record=True, width=400)
    console.print(render(snap, list(ROBOTS), 0))
    text = console.export_text()
    assert "Canaries" in text and "candidate 90.0% of 40" in text and "points [" in text
    for r in ROBOTS:  # the whole fleet on v2 now
        fleet.grasps(r, "v2", 10, 5)
    assert _done(snapshot(fleet.sessions), config, list(ROBOTS))
    fleet.engine.dispose()
