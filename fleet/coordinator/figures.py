"""What the store says about the fleet now: the figures `/metrics` exports and the alerts judge.

Read in a handful of queries (one scan of the episodes table, grouped; the rest are small tables
or an index) and cached for `ttl_s`, so that a scrape every 15 s, several Prometheus servers or
the alert notifier all cost the database one read per `ttl_s`, never a query per robot. The blob
store's size is a walk over its files, so it is cached for longer (`blob_ttl_s`); its disk's
usage is one statvfs call.

Opening hours and consent are judged on the wall clock: an alert is for a person, in real time
(the scheduler judges hours on the robots' own clock, which a simulator may run faster).
"""

from __future__ import annotations

import os
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import case, func, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.coordinator.canary_rollout import CanaryState, read_canary
from fleet.coordinator.scheduler import is_open
from fleet.store.consent import COLLECT, allows
from fleet.store.schema import CollectionSession, EpisodeRow, Home, Model, RobotRow

# Live success is exported for the models of the last few promotions only (and the random
# policy), so that its label set stays bounded however many models a fleet has trained.
LIVE_MODELS = 3


@dataclass(frozen=True)
class RobotFigures:
    robot_id: str
    home_id: str | None
    online: bool
    state: str
    battery_base: float | None
    battery_computer: float | None
    pending_episodes: int
    episodes: int
    model_version: str | None
    last_seen: float | None


@dataclass(frozen=True)
class HomeFigures:
    home_id: str
    open: bool
    collection_allowed: bool
    # When the owner's consent ends; None while there is no end, no consent, or it was withdrawn.
    consent_expires: float | None
    episodes: int


@dataclass(frozen=True)
class LiveSuccess:
    robot_id: str
    model_version: str | None  # None: the random policy
    grasps: int
    successes: int


@dataclass(frozen=True)
class ModelFigures:
    by_status: dict[str, int]
    # Promotion records taken so far (promotions and rollbacks): the highest promotion number.
    promotions: int
    current: tuple[str, float] | None  # (version, promoted at)
    # The newest rejected model and when it was made (it is judged as soon as it is made).
    last_rejected: tuple[str, float] | None


@dataclass(frozen=True)
class BlobFigures:
    bytes: int
    files: int
    disk_used_ratio: float
    disk_free_bytes: int


@dataclass(frozen=True)
class FleetFigures:
    at: float  # wall clock of the read
    read_s: float  # how long the store took to answer
    robots: list[RobotFigures]
    homes: list[HomeFigures]
    live: list[LiveSuccess]
    sessions: dict[str, int]
    models: ModelFigures
    # Wall clock of the newest stored episode; 0.0 when none was ever stored.
    last_received_at: float
    blobs: BlobFigures
    # The running canary, or else the latest decided one (None before the first).
    canary: CanaryState | None = None


def read_robots_and_episodes(db: Session) -> tuple[list[RobotFigures], dict[tuple, tuple[int, int]]]:
    """Active robots, and (grasps, successes) by (robot, home, model) from one grouped scan."""
    grouped = {
        (robot, home, model): (n, int(wins or 0))
        for robot, home, model, n, wins in db.execute(
            select(
                EpisodeRow.robot_id,
                EpisodeRow.home_id,
                EpisodeRow.model_version,
                func.count(),
                func.sum(case((EpisodeRow.success, 1), else_=0)),
            ).group_by(EpisodeRow.robot_id, EpisodeRow.home_id, EpisodeRow.model_version)
        )
    }
    per_robot: dict[str, int] = {}
    for (robot, _, _), (n, _) in grouped.items():
        per_robot[robot] = per_robot.get(robot, 0) + n
    robots = [
        RobotFigures(
            r.robot_id,
            r.home_id,
            r.online,
            r.state,
            r.battery_base,
            r.battery_computer,
            r.pending_episodes,
            per_robot.get(r.robot_id, 0),
            r.model_version,
            r.last_seen,
        )
        for r in db.scalars(select(RobotRow).where(RobotRow.status == "active").order_by(RobotRow.robot_id))
    ]
    return robots, grouped


def read_homes(db: Session, grouped: dict[tuple, tuple[int, int]], now: float) -> list[HomeFigures]:
    per_home: dict[str, int] = {}
    for (_, home, _), (n, _) in grouped.items():
        per_home[home] = per_home.get(home, 0) + n
    return [
        HomeFigures(
            h.home_id,
            is_open(h, now),
            allows(h, COLLECT, now),
            h.consent_expires if h.consent_at is not None and h.consent_withdrawn_at is None else None,
            per_home.get(h.home_id, 0),
        )
        for h in db.scalars(select(Home).order_by(Home.home_id))
    ]


def read_models(db: Session) -> ModelFigures:
    rows = db.execute(
        select(Model.version, Model.status, Model.created_at, Model.promoted_at, Model.promotion_seq)
    ).all()
    by_status: dict[str, int] = {}
    for row in rows:
        by_status[row.status] = by_status.get(row.status, 0) + 1
    current = next(((r.version, r.promoted_at or 0.0) for r in rows if r.status == "promoted"), None)
    rejected = max((r for r in rows if r.status == "rejected"), key=lambda r: r.created_at, default=None)
    return ModelFigures(
        by_status,
        max((r.promotion_seq or 0 for r in rows), default=0),
        current,
        (rejected.version, rejected.created_at) if rejected is not None else None,
    )


def live_success(db: Session, grouped: dict[tuple, tuple[int, int]]) -> list[LiveSuccess]:
    """Per robot, for the random policy and the models of the last LIVE_MODELS promotions."""
    recent = set(
        db.scalars(
            select(Model.version)
            .where(Model.promoted_at.is_not(None))
            .order_by(Model.promoted_at.desc())
            .limit(LIVE_MODELS)
        )
    )
    totals: dict[tuple[str, str | None], tuple[int, int]] = {}
    for (robot, _, model), (n, wins) in grouped.items():
        if model is None or model in recent:
            grasps, successes = totals.get((robot, model), (0, 0))
            totals[(robot, model)] = (grasps + n, successes + wins)
    return [
        LiveSuccess(robot, model, n, wins) for (robot, model), (n, wins) in sorted(totals.items(), key=str)
    ]


def count_blobs(root: Path) -> tuple[int, int]:
    """(files, bytes) of the blob store: a walk over its folders."""
    files = size = 0
    for folder in os.scandir(root):
        if folder.is_dir() and len(folder.name) == 2:
            for entry in os.scandir(folder.path):
                if not entry.name.startswith("."):
                    try:
                        size += entry.stat().st_size
                        files += 1
                    except FileNotFoundError:  # deleted by a forget meanwhile
                        continue
    return files, size


def read_figures(
    sessions: sessionmaker[Session], blob_root: Path, blob_count: tuple[int, int]
) -> FleetFigures:
    started, now = time.monotonic(), time.time()
    disk = shutil.disk_usage(blob_root)
    blobs = BlobFigures(
        blob_count[1], blob_count[0], (disk.total - disk.free) / disk.total if disk.total else 0.0, disk.free
    )
    with sessions() as db:
        robots, grouped = read_robots_and_episodes(db)
        homes = read_homes(db, grouped, now)
        live = live_success(db, grouped)
        by_state = dict(
            db.execute(
                select(CollectionSession.status, func.count()).group_by(CollectionSession.status)
            ).all()
        )
        models = read_models(db)
        last = db.scalar(select(func.max(EpisodeRow.received_at))) or 0.0
        canary = read_canary(db)
    return FleetFigures(
        now, time.monotonic() - started, robots, homes, live, by_state, models, float(last), blobs, canary
    )


class FiguresCache:
    """The latest figures, read again once they are `ttl_s` old; one read at a time."""

    def __init__(
        self, sessions: sessionmaker[Session], blob_root: Path, ttl_s: float = 5.0, blob_ttl_s: float = 60.0
    ) -> None:
        self.sessions = sessions
        self.blob_root = Path(blob_root)
        self.ttl_s = ttl_s
        self.blob_ttl_s = blob_ttl_s
        self._lock = threading.Lock()
        self._figures: FleetFigures | None = None
        self._read_at = -float("inf")
        self._blob_count: tuple[int, int] | None = None
        self._counted_at = -float("inf")

    def get(self) -> FleetFigures:
        with self._lock:
            now = time.monotonic()
            if self._blob_count is None or now - self._counted_at >= self.blob_ttl_s:
                self._blob_count, self._counted_at = count_blobs(self.blob_root), now
            if self._figures is None or now - self._read_at >= self.ttl_s:
                self._figures = read_figures(self.sessions, self.blob_root, self._blob_count)
                self._read_at = now
            return self._figures
