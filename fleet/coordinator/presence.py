"""Which robots are online (liveliness tokens) and how they are doing (heartbeats).

Heartbeats arrive at ~1 Hz per robot; they are written in batches by one thread into the robots'
latest state and the battery time series. The queue is bounded: when it is full, heartbeats are
dropped and counted (the next one carries the same information); so are heartbeats beyond a
robot's rate limit, which is judged on the key before anything else. Zenoh's callback only
limits and enqueues the raw bytes; decoding happens on the presence thread, so a flood of invalid
heartbeats fills (and overflows, counted) this queue and never holds up Zenoh's threads, which
also carry the episode deliveries and the status queries.

A robot's home comes from the registry (`fleet apply`, `fleet robots`): a heartbeat never moves a
robot to another home (a mismatch is counted as "wrong_home"), and, where consent is required,
never creates a home or gives a robot its first one. A batch that the database refuses is
written again update by update, so one bad heartbeat costs only itself (counted in `errors`).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh
from sqlalchemy import insert, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.coordinator.limits import RateLimiter
from fleet.coordinator.workers import Worker
from fleet.protocol import Decoder, Heartbeat, Keys, ProtocolError, Refusal
from fleet.store.database import insert_ignoring_existing
from fleet.store.schema import BatteryReading, Home, RobotRow

log = logging.getLogger("fleet.presence")


@dataclass(frozen=True)
class _Liveliness:
    robot_id: str
    online: bool


@dataclass(frozen=True)
class _Raw:
    """A heartbeat as it arrived, decoded on the presence thread."""

    key: str
    payload: bytes


def _new_robot_row(robot_id: str, now: float) -> dict:
    return {
        "robot_id": robot_id,
        "first_seen": now,
        "online": False,
        "state": "offline",
        "docked": False,
        "pending_episodes": 0,
    }


class PresenceTracker:
    def __init__(
        self,
        sessions: sessionmaker[Session],
        keys: Keys,
        decoder: Decoder,
        *,
        queue_max: int = 10_000,
        rate_limit: RateLimiter | None = None,
        require_consent: bool = True,
    ) -> None:
        self.sessions = sessions
        self.keys = keys
        self.decoder = decoder
        self.rate_limit = rate_limit
        self.require_consent = require_consent
        self._counts_lock = threading.Lock()
        self.heartbeats = 0
        self.dropped = 0
        self.errors = 0
        self._warned: set[str] = set()  # robots whose wrong home was logged once
        # Only the coordinator process that holds the control lease records presence; the
        # others (ingest workers) would write every heartbeat once more.
        self.active = False
        self._queue: queue.Queue[_Raw | Heartbeat | _Liveliness] = queue.Queue(maxsize=queue_max)
        self._stop = threading.Event()
        self.worker = Worker("presence", self._run)

    def start(self) -> None:
        self.worker.start()

    @property
    def queue_depth(self) -> int:
        """Heartbeats and liveliness changes waiting to be written."""
        return self._queue.qsize()

    def _count(self, name: str, n: int = 1) -> None:
        with self._counts_lock:
            setattr(self, name, getattr(self, name) + n)

    def set_active(self, active: bool) -> None:
        """Start or stop recording; on starting, nothing is online until its token or heartbeat says so."""
        if active and not self.active:
            self._mark_all_offline()
        self.active = active

    def stop(self) -> None:
        self._stop.set()
        self.worker.join(timeout=10)

    def on_heartbeat(self, sample: zenoh.Sample) -> None:
        if not self.active:
            return
        key = str(sample.key_expr)
        if self.rate_limit is not None and not self.rate_limit.allow(key):
            self._count("dropped")
            return
        self._offer(_Raw(key, sample.payload.to_bytes()))

    def _decoded(self, raw: _Raw) -> Heartbeat | None:
        try:
            return self.decoder.decode(Heartbeat, raw.payload, key_robot_id=self.keys.robot_id_of(raw.key))
        except ProtocolError:
            return None

    def on_liveliness(self, sample: zenoh.Sample) -> None:
        if not self.active:
            return
        try:
            robot_id = self.keys.robot_id_of(str(sample.key_expr))
        except ProtocolError as exc:
            self.decoder.rejected.add(exc.reason)
            return
        self._offer(_Liveliness(robot_id, sample.kind == zenoh.SampleKind.PUT))

    def _offer(self, item: _Raw | _Liveliness) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self._count("dropped")

    def _run(self, beat: Callable[[], None]) -> None:
        while not self._stop.is_set():
            beat()
            try:
                batch = [self._queue.get(timeout=0.2)]
            except queue.Empty:
                continue
            while len(batch) < 500:
                try:
                    batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            updates = [
                u for u in (self._decoded(i) if isinstance(i, _Raw) else i for i in batch) if u is not None
            ]
            if updates:
                self.write(updates)

    def write(self, batch: list[Heartbeat | _Liveliness]) -> None:
        """Write a batch of updates in one transaction; if the database refuses it, one by one."""
        try:
            self._write(batch)
            return
        except Exception as exc:  # one bad update must not cost the batch
            log.warning(
                "writing %d presence updates failed (%s); writing them one by one",
                len(batch),
                (str(exc).splitlines() or [""])[0][:200],
            )
        for item in batch:
            try:
                self._write([item])
            except Exception as exc:  # a failing database must not kill presence tracking
                self._count("errors")
                log.error(
                    "presence update of %s not written: %s",
                    item.robot_id,
                    (str(exc).splitlines() or [""])[0][:200],
                )

    def problems(self) -> list[str]:
        return self.worker.problems()

    def _write(self, batch: list[Heartbeat | _Liveliness]) -> None:
        """One short transaction: the robots' rows read at once, each updated to its latest state,
        every heartbeat's battery reading inserted in one statement. (It shares SQLite's one
        writer with ingest: a row read per heartbeat held the lock for 125 ms a batch at 400
        robots, and every ack waited behind it.)"""
        now = time.time()
        beats = [item for item in batch if isinstance(item, Heartbeat)]
        with self.sessions.begin() as db:
            ids = sorted({item.robot_id for item in batch})
            robots = {r.robot_id: r for r in db.scalars(select(RobotRow).where(RobotRow.robot_id.in_(ids)))}
            missing = [robot_id for robot_id in ids if robot_id not in robots]
            if missing:  # ingest may create the same robots at this moment: theirs or ours, one row
                insert_ignoring_existing(
                    db,
                    RobotRow.__table__,
                    [_new_robot_row(robot_id, now) for robot_id in missing],
                    "robot_id",
                )
                robots |= {
                    r.robot_id: r for r in db.scalars(select(RobotRow).where(RobotRow.robot_id.in_(missing)))
                }
            for item in batch:
                robot = robots[item.robot_id]
                robot.last_seen = now
                if isinstance(item, _Liveliness):
                    robot.online = item.online
                    if not item.online:
                        robot.state = "offline"
                    continue
                robot.online = True
                robot.state = item.state.value
                robot.battery_base = item.battery.base
                robot.battery_computer = item.battery.computer
                robot.model_version = item.model_version
                robot.session_id = item.session_id
                robot.docked = item.docked
                robot.pending_episodes = item.pending_episodes
                robot.last_heartbeat = item.time
                if item.home_id:
                    self._claim_home(db, robot, item.home_id, now)
            if beats:
                db.execute(
                    insert(BatteryReading),
                    [
                        {
                            "robot_id": b.robot_id,
                            "time": b.time,
                            "base": b.battery.base,
                            "computer": b.battery.computer,
                            "state": b.state.value,
                        }
                        for b in beats
                    ],
                )
        self._count("heartbeats", len(beats))

    def _claim_home(self, db: Session, robot: RobotRow, home_id: str, now: float) -> None:
        """What a heartbeat's home may change: a lab robot's first home, never a recorded one."""
        if robot.home_id == home_id:
            return
        if robot.home_id is not None:
            self.decoder.rejected.add(Refusal.WRONG_HOME)
            if robot.robot_id not in self._warned:
                self._warned.add(robot.robot_id)
                log.warning(
                    "robot %s says it is in home %s; the registry has it in %s (unchanged)",
                    robot.robot_id,
                    home_id,
                    robot.home_id,
                )
            return
        if self.require_consent:
            return  # homes and their robots come from the registry
        robot.home_id = home_id
        if db.get(Home, home_id) is None:
            db.add(Home(home_id=home_id, name=home_id, created_at=now))
            db.flush()

    def _mark_all_offline(self) -> None:
        """After a restart nothing is known to be online until its token is seen again."""
        with self.sessions.begin() as db:
            for robot in db.scalars(select(RobotRow).where(RobotRow.online.is_(True))):
                robot.online = False
                robot.state = "offline"
