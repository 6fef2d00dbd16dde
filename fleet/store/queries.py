"""Read-side queries of the store: what `fleet status` and reports show."""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import case, func, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.schema import Canary, CollectionSession, EpisodeRow, Home, Model, Rejection, RobotRow


@dataclass(frozen=True)
class RobotStatus:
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
    robots: list[RobotStatus]
    homes: list[HomeRow]
    sessions: list[CollectionSession]
    rejections: dict[str, int]


def fleet_overview(sessions: sessionmaker[Session], recent_sessions: int = 20) -> Overview:
    with sessions() as db:
        per_robot = dict(
            db.execute(select(EpisodeRow.robot_id, func.count()).group_by(EpisodeRow.robot_id)).all()
        )
        robots = [
            RobotStatus(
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
            for r in db.scalars(select(RobotRow).order_by(RobotRow.robot_id))
        ]
        per_home = {
            home: (n, succ or 0)
            for home, n, succ in db.execute(
                select(
                    EpisodeRow.home_id, func.count(), func.sum(case((EpisodeRow.success, 1), else_=0))
                ).group_by(EpisodeRow.home_id)
            ).all()
        }
        # The robots registered in each home and in service, as `fleet homes list` counts them.
        registered = dict(
            db.execute(
                select(RobotRow.home_id, func.count())
                .where(RobotRow.status == "active")
                .group_by(RobotRow.home_id)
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
) -> tuple[int, list[EpisodeRow]]:
    """(how many match, the newest `limit` of them): a curator's view of the store."""
    conditions = [
        column == value
        for column, value in (
            (EpisodeRow.robot_id, where.robot_id),
            (EpisodeRow.home_id, where.home_id),
            (EpisodeRow.session_id, where.session_id),
            (EpisodeRow.success, where.success),
            (EpisodeRow.flagged, where.flagged),
        )
        if value is not None
    ]
    if where.since is not None:
        conditions.append(EpisodeRow.received_at >= where.since)
    with sessions() as db:
        total = db.scalar(select(func.count()).select_from(EpisodeRow).where(*conditions))
        newest = (
            select(EpisodeRow)
            .where(*conditions)
            .order_by(EpisodeRow.received_at.desc(), EpisodeRow.episode_id)
        )
        return total, list(db.scalars(newest.limit(limit)))


def grasps_by_robot_and_model(sessions: sessionmaker[Session]) -> dict[tuple[str, str], tuple[int, int]]:
    """(robot, the model that chose the grasp or "random") -> (grasps, successes)."""
    successes = func.sum(case((EpisodeRow.success, 1), else_=0))
    query = select(EpisodeRow.robot_id, EpisodeRow.model_version, func.count(), successes).group_by(
        EpisodeRow.robot_id, EpisodeRow.model_version
    )
    with sessions() as db:
        rows = db.execute(query).all()
    return {(robot, model or "random"): (n, s or 0) for robot, model, n, s in rows}


def models_by_age(sessions: sessionmaker[Session]) -> list[Model]:
    """Every model, the oldest first (read: the rows are detached from their session)."""
    with sessions() as db:
        return list(db.scalars(select(Model).order_by(Model.created_at)))


def canaries_by_age(sessions: sessionmaker[Session]) -> list[Canary]:
    """Every canary, in the order they started (read: the rows are detached from their session)."""
    with sessions() as db:
        return list(db.scalars(select(Canary).order_by(Canary.started_at)))
