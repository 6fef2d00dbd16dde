"""The scheduler on a real SQLite store: batteries, opening hours, diversity, restarts."""

from __future__ import annotations

import datetime as dt
import uuid
from pathlib import Path

from sqlalchemy import func, select

from fleet.coordinator.scheduler import Scheduler, SchedulerConfig
from fleet.protocol import CommandKind
from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.store.schema import CollectionSession, EpisodeRow, Home, RobotRow

TEN_AM = dt.datetime(2026, 12, 14, 10, 0, tzinfo=dt.UTC).timestamp()  # a Monday


def _store(tmp_path: Path):
    return session_factory(open_engine(sqlite_url(tmp_path / "fleet.db")))


def _add(
    sessions, *, homes: dict[str, list | None], robots: dict[str, tuple[str, float]], now: float = TEN_AM
) -> None:
    with sessions.begin() as db:
        for home_id, hours in homes.items():
            db.add(
                Home(
                    home_id=home_id,
                    name=home_id,
                    created_at=now,
                    hours=hours,
                    consent_by="owner",
                    consent_at=0.0,
                    consent_scope=["collect", "train"],
                )
            )
        for robot_id, (home_id, battery) in robots.items():
            db.add(
                RobotRow(
                    robot_id=robot_id,
                    home_id=home_id,
                    online=True,
                    state="idle",
                    battery_base=battery,
                    battery_computer=battery,
                    last_heartbeat=now,
                    first_seen=now,
                )
            )


def _episodes(sessions, home_id: str, n: int, session_id: str | None = None, robot_id: str = "rx") -> None:
    with sessions.begin() as db:
        for _ in range(n):
            db.add(
                EpisodeRow(
                    episode_id=str(uuid.uuid4()),
                    robot_id=robot_id,
                    home_id=home_id,
                    session_id=session_id,
                    time=0.0,
                    received_at=0.0,
                    image_sha256="0" * 64,
                    image_width=8,
                    image_height=8,
                    u=1.0,
                    v=1.0,
                    theta_deg=0.0,
                    angle_bin=9,
                    success=False,
                    battery_base=1.0,
                    battery_computer=1.0,
                    base_pose=[0, 0, 0],
                )
            )


def _kinds(actions) -> list[tuple[str, CommandKind]]:
    return sorted((a.command.robot_id, a.command.kind) for a in actions)


def test_session_ends_when_the_battery_runs_low_and_the_robot_is_sent_to_charge(tmp_path: Path) -> None:
    sessions = _store(tmp_path)
    _add(sessions, homes={"h1": None}, robots={"r1": ("h1", 0.9)})
    scheduler = Scheduler(sessions, SchedulerConfig(min_battery=0.2))
    assert _kinds(scheduler.tick()) == [("r1", CommandKind.START_SESSION)]
    with sessions.begin() as db:
        robot = db.get(RobotRow, "r1")
        robot.battery_base, robot.session_id, robot.state = 0.15, "whatever", "collecting"
    actions = scheduler.tick()
    assert _kinds(actions) == [("r1", CommandKind.CHARGE)]
    with sessions() as db:
        s = db.scalars(select(CollectionSession)).one()
    assert (s.status, s.end_reason) == ("ended", "battery low")


def test_a_robot_whose_battery_would_not_last_is_sent_to_charge_not_scheduled(tmp_path: Path) -> None:
    sessions = _store(tmp_path)
    _add(sessions, homes={"h1": None}, robots={"r1": ("h1", 0.4)})
    # A 30 min session drains a third of the base battery: 0.4 would end below 0.2.
    actions = Scheduler(sessions, SchedulerConfig(min_battery=0.2, session_s=1800)).tick()
    assert _kinds(actions) == [("r1", CommandKind.CHARGE)]


def test_a_home_outside_its_hours_gets_no_session(tmp_path: Path) -> None:
    sessions = _store(tmp_path)
    _add(
        sessions,
        homes={"evening": [[None, 18, 22]], "weekdays": [[0, 9, 17], [1, 9, 17]]},
        robots={"r1": ("evening", 1.0), "r2": ("weekdays", 1.0)},
    )
    actions = Scheduler(sessions).tick()
    assert _kinds(actions) == [("r2", CommandKind.START_SESSION)]
    s = next(a.command for a in actions if a.command.robot_id == "r2")
    assert (
        s.ends_at == dt.datetime(2026, 12, 14, 10, 30, tzinfo=dt.UTC).timestamp()
    )  # 30 min session, home open until 17:00


def test_a_session_ends_at_the_homes_closing_time(tmp_path: Path) -> None:
    sessions = _store(tmp_path)
    _add(sessions, homes={"h": [[None, 9, 10.25]]}, robots={"r1": ("h", 1.0)})
    scheduler = Scheduler(sessions)
    (start,) = scheduler.tick()
    assert start.command.ends_at == TEN_AM + 15 * 60
    with sessions.begin() as db:
        db.get(RobotRow, "r1").last_heartbeat = TEN_AM + 16 * 60
    assert _kinds(scheduler.tick()) == [("r1", CommandKind.STOP_SESSION)]


def test_the_scheduler_favours_the_home_with_less_data(tmp_path: Path) -> None:
    sessions = _store(tmp_path)
    _add(sessions, homes={"rich": None, "poor": None}, robots={"r1": ("rich", 1.0), "r2": ("poor", 1.0)})
    _episodes(sessions, "rich", 50)
    _episodes(sessions, "poor", 5)
    actions = Scheduler(sessions, SchedulerConfig(max_active=1)).tick()
    assert _kinds(actions) == [("r2", CommandKind.START_SESSION)]
    # And it sets a larger target for the home with less data.
    assert actions[0].command.target_grasps > SchedulerConfig().target_grasps


def test_a_session_ends_on_its_target(tmp_path: Path) -> None:
    sessions = _store(tmp_path)
    _add(sessions, homes={"h": None}, robots={"r1": ("h", 1.0)})
    scheduler = Scheduler(sessions, SchedulerConfig(target_grasps=10))
    (start,) = scheduler.tick()
    _episodes(sessions, "h", 10, session_id=start.command.session_id, robot_id="r1")
    actions = scheduler.tick()
    assert ("r1", CommandKind.STOP_SESSION) in _kinds(actions)


def test_a_restart_keeps_sessions_and_the_schedule(tmp_path: Path) -> None:
    sessions = _store(tmp_path)
    _add(sessions, homes={"h": None}, robots={"r1": ("h", 1.0)})
    (start,) = Scheduler(sessions).tick()
    # A new coordinator process: a new engine and scheduler on the same file.
    restarted = _store(tmp_path)
    assert Scheduler(restarted).tick() == []
    with restarted() as db:
        active = list(db.scalars(select(CollectionSession).where(CollectionSession.status == "active")))
    assert [s.session_id for s in active] == [start.command.session_id]


def test_no_session_without_valid_consent_and_a_withdrawal_ends_the_running_one(tmp_path: Path) -> None:
    sessions = _store(tmp_path)
    _add(
        sessions,
        homes={"given": None, "none": None, "expired": None, "later": None},
        robots={"r1": ("given", 0.9), "r2": ("none", 0.9), "r3": ("expired", 0.9), "r4": ("later", 0.9)},
    )
    with sessions.begin() as db:
        db.get(Home, "none").consent_at = None
        db.get(Home, "expired").consent_expires = 1.0  # long ago
        db.get(Home, "later").consent_at = 4e9  # in 2096
    actions = Scheduler(sessions).tick()
    assert _kinds(actions) == [("r1", CommandKind.START_SESSION)]
    with sessions.begin() as db:
        db.get(Home, "given").consent_withdrawn_at = 2.0
    (stop,) = Scheduler(sessions).tick()
    assert (stop.command.robot_id, stop.command.kind) == ("r1", CommandKind.STOP_SESSION)
    with sessions() as db:
        assert [(s.status, s.end_reason) for s in db.scalars(select(CollectionSession))] == [
            ("ended", "consent withdrawn")
        ]
    assert Scheduler(sessions).tick() == []
    # A lab that keeps no consent records plans sessions anywhere.
    assert len(Scheduler(sessions, require_consent=False).tick()) == 4


def test_a_robot_that_keeps_leaving_its_sessions_is_offered_fewer(tmp_path: Path) -> None:
    """An agent at its own --max-episodes leaves every session at once: it is offered the next
    only after a back-off that doubles, not every round (before: a new session every 2 s)."""
    sessions = _store(tmp_path)
    _add(sessions, homes={"h1": None}, robots={"r1": ("h1", 1.0)})
    config = SchedulerConfig(decline_backoff_s=600.0)
    scheduler = Scheduler(sessions, config)

    def at(t: float) -> list[tuple[str, CommandKind]]:
        with sessions.begin() as db:  # its heartbeat: idle, in no session
            r = db.get(RobotRow, "r1")
            r.last_heartbeat, r.session_id, r.state = TEN_AM + t, None, "idle"
        return _kinds(scheduler.tick())

    assert at(0) == [("r1", CommandKind.START_SESSION)]
    assert at(61) == [("r1", CommandKind.STOP_SESSION)]  # it left the session without a grasp
    assert at(62) == [] and at(599) == []
    assert at(600) == [("r1", CommandKind.START_SESSION)]
    assert at(661) == [("r1", CommandKind.STOP_SESSION)]
    assert at(1500) == []  # twice as long now: 1,200 s after the last one started
    assert at(1800) == [("r1", CommandKind.START_SESSION)]
    # A session with a grasp in it ends the streak: the next is offered at once.
    with sessions.begin() as db:
        current = db.scalars(select(CollectionSession).where(CollectionSession.status == "active")).one()
    _episodes(sessions, "h1", 1, session_id=current.session_id, robot_id="r1")
    assert at(1861) == [("r1", CommandKind.STOP_SESSION)]
    assert at(1862) == [("r1", CommandKind.START_SESSION)]
    with sessions.begin() as db:
        assert db.scalar(select(func.count()).select_from(CollectionSession)) == 4
