"""Planning collection sessions: which robot collects, where, until when, for how many grasps.

Each tick, from what the store knows (robots online and their batteries, homes' opening hours,
episodes per home), the scheduler:
- ends active sessions that reached their target, hit the home's closing time, whose home's
  consent was withdrawn or expired, or whose robot will run low on battery before the session
  would end (that robot is sent to charge);
- starts sessions for idle, active robots whose home is open, whose owner consents to collection
  now, and whose batteries will last the session,
  the robots in the homes with the least data first, up to `max_active` sessions at once.
Sessions live in the database, so a restarted coordinator carries on with the same ones. Times
are the fleet's clock: each robot's own, from its heartbeats (the simulator's runs fast).
"""

from __future__ import annotations

import datetime as dt
import logging
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from zoneinfo import ZoneInfo

from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.protocol import Command, CommandKind
from fleet.store.consent import COLLECT, allows
from fleet.store.schema import CollectionSession, EpisodeRow, Home, RobotRow

log = logging.getLogger("fleet.scheduler")


@dataclass(kw_only=True)
class SchedulerConfig:
    # Sessions running at once at most (a fleet may have fewer operators or less bandwidth than robots).
    max_active: int = 100
    # Length of a session, in fleet-clock seconds: the robots' own clock (their heartbeats' time),
    # which a simulator runs faster than the wall clock (`--clock-speed`, 60 by default).
    session_s: float = 1800.0
    # Grasps per session (more in homes with less data).
    target_grasps: int = 60
    # No battery may be planned to fall below this share: a session is not started, and a running
    # one is ended, if a battery would.
    min_battery: float = 0.2
    # Drain per hour of collecting, to predict the batteries at the session's end (the paper:
    # the base lasts 1.5 h, the laptop 3 h).
    base_drain_per_h: float = 1 / 1.5
    computer_drain_per_h: float = 1 / 3.0
    # A docked robot goes back to work only when charged this far.
    resume_battery: float = 0.9
    # Grasps a robot's target grows by, for each home with more data than its own (diversity).
    underrepresented_bonus: int = 20
    # A robot that left its last session without a grasp (an agent at its own --max-episodes, one
    # that refuses work) is offered the next only this long after that one started (fleet-clock
    # seconds), twice as long after each further such session, up to the maximum.
    decline_backoff_s: float = 600.0
    decline_backoff_max_s: float = 6 * 3600.0


LEFT = "robot left the session"


def is_open(home: Home, at: float) -> bool:
    """Whether collection is allowed in `home` at fleet time `at` (seconds since the epoch)."""
    if not home.hours:
        return True
    local = dt.datetime.fromtimestamp(at, ZoneInfo(home.timezone or "UTC"))
    hour = local.hour + local.minute / 60
    return any(
        (day is None or day == local.weekday()) and start <= hour < end for day, start, end in home.hours
    )


def closes_at(home: Home, at: float) -> float | None:
    """Fleet time at which the opening interval containing `at` ends (None: never closes)."""
    if not home.hours:
        return None
    local = dt.datetime.fromtimestamp(at, ZoneInfo(home.timezone or "UTC"))
    hour = local.hour + local.minute / 60
    ends = [
        end
        for day, start, end in home.hours
        if (day is None or day == local.weekday()) and start <= hour < end
    ]
    if not ends:
        return at
    midnight = local.replace(hour=0, minute=0, second=0, microsecond=0)
    return (midnight + dt.timedelta(hours=max(ends))).timestamp()


@dataclass(frozen=True)
class Action:
    """A command for a robot that the scheduler decided on, to be published by the coordinator."""

    command: Command


class Scheduler:
    def __init__(
        self,
        sessions: sessionmaker[Session],
        config: SchedulerConfig | None = None,
        *,
        require_consent: bool = True,
        fence: Callable[[Session], None] | None = None,
    ) -> None:
        self.sessions = sessions
        # The control lease's check, run before each round commits: a scheduler that lost its
        # lease (or whose round outlasted it) starts and ends no session.
        self.fence = fence
        self.config = config or SchedulerConfig()
        # Plan sessions only in homes whose owner consents to collection now (and end them when not).
        self.require_consent = require_consent

    def tick(self) -> list[Action]:
        """One planning round; returns the commands to send. All state changes are committed."""
        actions: list[Action] = []
        c = self.config
        with self.sessions.begin() as db:
            robots = {r.robot_id: r for r in db.scalars(select(RobotRow))}
            homes = {h.home_id: h for h in db.scalars(select(Home))}
            per_home = dict(
                db.execute(select(EpisodeRow.home_id, func.count()).group_by(EpisodeRow.home_id)).all()
            )
            active = list(db.scalars(select(CollectionSession).where(CollectionSession.status == "active")))
            for s in active:
                robot = robots.get(s.robot_id)
                reason = self._end_reason(db, s, robot, homes.get(s.home_id))
                if reason is None:
                    continue
                s.status, s.end_reason = "ended", reason
                kind = CommandKind.CHARGE if reason == "battery low" else CommandKind.STOP_SESSION
                actions.append(self._command(s.robot_id, kind, s, robot))
                log.info("session %s of %s in %s ended: %s", s.session_id, s.robot_id, s.home_id, reason)
            running = {s.robot_id for s in active if s.status == "active"}
            slots = c.max_active - len(running)
            # A robot whose session just ended waits for the next round (it has a command to act on).
            busy = {s.robot_id for s in active}
            candidates = [
                r
                for r in robots.values()
                if r.robot_id not in busy
                and r.online
                and r.status == "active"
                and r.home_id in homes
                and r.last_heartbeat is not None
                and (not self.require_consent or allows(homes[r.home_id], COLLECT))
                and not self._declining(db, r)
            ]
            # The homes with the least data first: diversity is what reduces the dataset's bias.
            candidates.sort(key=lambda r: (per_home.get(r.home_id, 0), r.robot_id))
            counts = sorted(per_home.get(h, 0) for h in homes)
            for robot in candidates:
                home = homes[robot.home_id]
                now = robot.last_heartbeat
                if not is_open(home, now):
                    continue
                ends = min(now + c.session_s, closes_at(home, now) or float("inf"))
                if not self._battery_lasts(robot, ends - now, c.min_battery):
                    if not robot.docked and robot.state != "charging":
                        actions.append(self._command(robot.robot_id, CommandKind.CHARGE, None, robot))
                        log.info(
                            "%s sent to charge before a session (base %.0f%%, computer %.0f%%)",
                            robot.robot_id,
                            100 * robot.battery_base,
                            100 * robot.battery_computer,
                        )
                    continue
                if robot.docked and min(robot.battery_base, robot.battery_computer) < c.resume_battery:
                    continue  # still charging
                if slots <= 0:
                    break
                richer = sum(1 for n in counts if n > per_home.get(robot.home_id, 0))
                s = CollectionSession(
                    session_id=f"s-{uuid.uuid4().hex[:12]}",
                    robot_id=robot.robot_id,
                    home_id=robot.home_id,
                    status="active",
                    starts_at=now,
                    ends_at=ends,
                    target_grasps=c.target_grasps + c.underrepresented_bonus * richer,
                    created_at=now,
                )
                db.add(s)
                slots -= 1
                actions.append(self._command(robot.robot_id, CommandKind.START_SESSION, s, robot))
                log.info(
                    "session %s: %s in %s, %d grasps",
                    s.session_id,
                    robot.robot_id,
                    robot.home_id,
                    s.target_grasps,
                )
            if self.fence is not None and (actions or db.new or db.dirty):
                db.flush()
                self.fence(db)
        return actions

    def stop(self, session_id: str, reason: str = "stopped by command") -> Action | None:
        with self.sessions.begin() as db:
            s = db.get(CollectionSession, session_id)
            if s is None or s.status != "active":
                return None
            s.status, s.end_reason = "ended", reason
            return self._command(s.robot_id, CommandKind.STOP_SESSION, s, db.get(RobotRow, s.robot_id))

    def _end_reason(
        self, db: Session, s: CollectionSession, robot: RobotRow | None, home: Home | None
    ) -> str | None:
        if self.require_consent and not allows(home, COLLECT):
            return "consent withdrawn"
        if robot is not None and robot.status != "active":
            return "robot retired"
        done = db.scalar(
            select(func.count()).select_from(EpisodeRow).where(EpisodeRow.session_id == s.session_id)
        )
        if done >= s.target_grasps:
            return "target reached"
        if robot is None or robot.last_heartbeat is None:
            return None
        now = robot.last_heartbeat
        if now >= s.ends_at or (home is not None and not is_open(home, now)):
            return "home closing time"
        if (
            robot.battery_base is not None
            and min(robot.battery_base, robot.battery_computer) < self.config.min_battery
        ):
            return "battery low"
        if robot.session_id is None and robot.state in ("idle", "charging") and now > s.starts_at + 60:
            return LEFT
        return None

    def _declining(self, db: Session, robot: RobotRow) -> bool:
        """Whether `robot` left its latest sessions without a grasp too recently to be offered one."""
        recent = db.scalars(
            select(CollectionSession)
            .where(CollectionSession.robot_id == robot.robot_id, CollectionSession.status == "ended")
            .order_by(CollectionSession.created_at.desc())
            .limit(8)
        ).all()
        ids = [s.session_id for s in recent]
        worked = set(
            db.scalars(select(EpisodeRow.session_id).where(EpisodeRow.session_id.in_(ids)).distinct())
        )
        streak = 0
        for s in recent:
            if s.end_reason != LEFT or s.session_id in worked:
                break
            streak += 1
        if streak == 0:
            return False
        wait = min(self.config.decline_backoff_s * 2 ** (streak - 1), self.config.decline_backoff_max_s)
        return robot.last_heartbeat < recent[0].starts_at + wait

    def _battery_lasts(self, robot: RobotRow, seconds: float, floor: float) -> bool:
        if robot.battery_base is None or robot.battery_computer is None:
            return False
        hours = seconds / 3600
        return (
            robot.battery_base - hours * self.config.base_drain_per_h >= floor
            and robot.battery_computer - hours * self.config.computer_drain_per_h >= floor
        )

    @staticmethod
    def _command(
        robot_id: str, kind: CommandKind, s: CollectionSession | None, robot: RobotRow | None
    ) -> Action:
        now = robot.last_heartbeat if robot is not None and robot.last_heartbeat is not None else 0.0
        return Action(
            Command(
                command_id=uuid.uuid4().hex,
                robot_id=robot_id,
                kind=kind,
                time=now,
                session_id=s.session_id if s is not None and kind is CommandKind.START_SESSION else None,
                home_id=s.home_id if s is not None else None,
                target_grasps=s.target_grasps
                if s is not None and kind is CommandKind.START_SESSION
                else None,
                ends_at=s.ends_at if s is not None and kind is CommandKind.START_SESSION else None,
            )
        )
