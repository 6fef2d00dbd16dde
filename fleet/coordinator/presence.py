"""Which robots are online (liveliness tokens) and how they are doing (heartbeats).

Heartbeats arrive at ~1 Hz per robot; they are written in batches by one thread into the robots'
latest state and the battery time series. The queue is bounded: when it is full, heartbeats are
dropped and counted (the next one carries the same information); so are heartbeats beyond a
robot's rate limit.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass

import zenoh
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from fleet.coordinator.limits import RateLimiter
from fleet.protocol import Decoder, Heartbeat, Keys, ProtocolError
from fleet.store.schema import BatteryReading, Home, Robot

log = logging.getLogger("fleet.presence")


@dataclass(frozen=True)
class _Liveliness:
    robot_id: str
    online: bool


class PresenceTracker:
    def __init__(self, sessions: sessionmaker[Session], keys: Keys, decoder: Decoder, *, queue_max: int = 10_000, rate_limit: RateLimiter | None = None) -> None:
        self.sessions = sessions
        self.keys = keys
        self.decoder = decoder
        self.heartbeats = 0
        self.dropped = 0
        self.rate_limit = rate_limit
        # Only the coordinator process that holds the control lease records presence; the
        # others (ingest workers) would write every heartbeat once more.
        self.active = False
        self._queue: queue.Queue[Heartbeat | _Liveliness] = queue.Queue(maxsize=queue_max)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fleet-presence", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def set_active(self, active: bool) -> None:
        """Start or stop recording; on starting, nothing is online until its token or heartbeat says so."""
        if active and not self.active:
            self._mark_all_offline()
        self.active = active

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def on_heartbeat(self, sample: zenoh.Sample) -> None:
        if not self.active:
            return
        try:
            robot_id = self.keys.robot_id_of(str(sample.key_expr))
            hb = self.decoder.decode(Heartbeat, sample.payload.to_bytes(), key_robot_id=robot_id)
        except ProtocolError:
            return
        if self.rate_limit is not None and not self.rate_limit.allow(robot_id):
            self.dropped += 1
            return
        self._offer(hb)

    def on_liveliness(self, sample: zenoh.Sample) -> None:
        if not self.active:
            return
        try:
            robot_id = self.keys.robot_id_of(str(sample.key_expr))
        except ProtocolError as exc:
            self.decoder.rejected.add(exc.reason)
            return
        self._offer(_Liveliness(robot_id, sample.kind == zenoh.SampleKind.PUT))

    def _offer(self, item: Heartbeat | _Liveliness) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                batch = [self._queue.get(timeout=0.2)]
            except queue.Empty:
                continue
            while len(batch) < 1000:
                try:
                    batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            try:
                self._write(batch)
            except Exception:  # a failing database must not kill presence tracking
                log.exception("writing %d presence updates failed", len(batch))

    def _write(self, batch: list[Heartbeat | _Liveliness]) -> None:
        now = time.time()
        with self.sessions.begin() as db:
            for item in batch:
                robot = db.get(Robot, item.robot_id) or self._new_robot(db, item.robot_id, now)
                robot.last_seen = now
                if isinstance(item, _Liveliness):
                    robot.online = item.online
                    if not item.online:
                        robot.state = "offline"
                    continue
                self.heartbeats += 1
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
                    robot.home_id = item.home_id
                    if db.get(Home, item.home_id) is None:
                        db.add(Home(home_id=item.home_id, name=item.home_id, created_at=now))
                        db.flush()
                db.add(BatteryReading(robot_id=item.robot_id, time=item.time, base=item.battery.base, computer=item.battery.computer, state=item.state.value))

    @staticmethod
    def _new_robot(db: Session, robot_id: str, now: float) -> Robot:
        robot = Robot(robot_id=robot_id, first_seen=now)
        db.add(robot)
        db.flush()
        return robot

    def _mark_all_offline(self) -> None:
        """After a restart nothing is known to be online until its token is seen again."""
        with self.sessions.begin() as db:
            for robot in db.scalars(select(Robot).where(Robot.online.is_(True))):
                robot.online = False
                robot.state = "offline"
