"""Read-side queries of the store: what `fleet status` and reports show."""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import case, func, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.schema import CollectionSession, Episode, Home, Rejection, Robot


@dataclass(frozen=True)
class RobotRow:
    robot_id: str
    online: bool
    state: str
    home_id: str | None
    battery_base: float | None
    battery_computer: float | None
    episodes: int
    pending_episodes: int
    model_version: str | None
    last_seen: float | None


@dataclass(frozen=True)
class HomeRow:
    home_id: str
    episodes: int
    success_rate: float
    robots: int  # registered in the home and in service (as `fleet homes list` counts them)


@dataclass(frozen=True)
class Overview:
    robots: list[RobotRow]
    homes: list[HomeRow]
    sessions: list[CollectionSession]
    rejections: dict[str, int]


def fleet_overview(sessions: sessionmaker[Session], recent_sessions: int = 20) -> Overview:
    with sessions() as db:
        per_robot = dict(db.execute(select(Episode.robot_id, func.count()).group_by(Episode.robot_id)).all())
        robots = [
            RobotRow(
                r.robot_id,
                r.online,
                r.state,
                r.home_id,
                r.battery_base,
                r.battery_computer,
                per_robot.get(r.robot_id, 0),
                r.pending_episodes,
                r.model_version,
                r.last_seen,
            )
            for r in db.scalars(select(Robot).order_by(Robot.robot_id))
        ]
        per_home = {
            home: (n, succ or 0)
            for home, n, succ in db.execute(
                select(Episode.home_id, func.count(), func.sum(case((Episode.success, 1), else_=0))).group_by(
                    Episode.home_id
                )
            ).all()
        }
        # The robots registered in each home and in service, as `fleet homes list` counts them.
        registered = dict(
            db.execute(
                select(Robot.home_id, func.count()).where(Robot.status == "active").group_by(Robot.home_id)
            ).all()
        )
        homes = []
        for h in db.scalars(select(Home).order_by(Home.home_id)):
            n, succ = per_home.get(h.home_id, (0, 0))
            homes.append(HomeRow(h.home_id, n, succ / n if n else 0.0, registered.get(h.home_id, 0)))
        recent = list(
            db.scalars(
                select(CollectionSession).order_by(CollectionSession.created_at.desc()).limit(recent_sessions)
            )
        )
        rejections = {r.reason: r.count for r in db.scalars(select(Rejection))}
    return Overview(robots, homes, recent, rejections)


@dataclass(frozen=True)
class EpisodeFilter:
    """What `fleet episodes list` narrows to; None leaves a field open."""

    robot_id: str | None = None
    home_id: str | None = None
    session_id: str | None = None
    since: float | None = None  # received at or after (wall clock)
    success: bool | None = None  # the current label (a curator's, if relabelled)
    flagged: bool | None = None


def find_episodes(
    sessions: sessionmaker[Session], where: EpisodeFilter, limit: int = 50
) -> tuple[int, list[Episode]]:
    """(how many match, the newest `limit` of them): a curator's view of the store."""
    conditions = [
        column == value
        for column, value in (
            (Episode.robot_id, where.robot_id),
            (Episode.home_id, where.home_id),
            (Episode.session_id, where.session_id),
            (Episode.success, where.success),
            (Episode.flagged, where.flagged),
        )
        if value is not None
    ]
    if where.since is not None:
        conditions.append(Episode.received_at >= where.since)
    with sessions() as db:
        total = db.scalar(select(func.count()).select_from(Episode).where(*conditions))
        newest = select(Episode).where(*conditions).order_by(Episode.received_at.desc(), Episode.episode_id)
        return total, list(db.scalars(newest.limit(limit)))
