"""Writing episodes exactly once: blobs first (durable), then one transaction per batch.

Ingest is at-least-once from the agents; idempotence by episode id makes it exactly-once in the
store. A batch is one transaction, so the cost of a durable commit (the fsync of the WAL) is paid
once per batch rather than once per episode.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

from sqlalchemy import select
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session, sessionmaker

from fleet.protocol import AckStatus
from fleet.protocol import Episode as EpisodeMessage
from fleet.store.blobs import BlobStore
from fleet.store.schema import Episode, Home, Robot


class EpisodeStore:
    def __init__(self, sessions: sessionmaker[Session], blobs: BlobStore) -> None:
        self.sessions = sessions
        self.blobs = blobs

    def store_batch(self, episodes: Sequence[EpisodeMessage]) -> list[AckStatus]:
        """Store what is new in `episodes`; return STORED or DUPLICATE for each, in order.

        Returns only after the transaction has committed; raises (storing nothing of this batch
        that the database would name) if the blob store or the database fails.
        """
        if not episodes:
            return []
        ids = [e.episode_id for e in episodes]
        with self.sessions() as db:
            known = set(db.scalars(select(Episode.episode_id).where(Episode.episode_id.in_(ids))))
        statuses: list[AckStatus] = []
        rows: list[dict] = []
        seen: set[str] = set()
        now = time.time()
        for message in episodes:
            if message.episode_id in known or message.episode_id in seen:
                statuses.append(AckStatus.DUPLICATE)
                continue
            seen.add(message.episode_id)
            statuses.append(AckStatus.STORED)
            rows.append(self._row(message, now))
        if rows:
            with self.sessions.begin() as db:
                self._ensure_homes_and_robots(db, rows, now)
                db.execute(_insert_ignoring_duplicates(db, rows))
        return statuses

    def _row(self, m: EpisodeMessage, now: float) -> dict:
        image_sha = self.blobs.put(m.image_png)
        depth_sha = self.blobs.put(m.depth_png) if m.depth_png is not None else None
        return {
            "episode_id": m.episode_id,
            "robot_id": m.robot_id,
            "home_id": m.home_id,
            "session_id": m.session_id,
            "model_version": m.model_version,
            "time": m.time,
            "received_at": now,
            "image_sha256": image_sha,
            "depth_sha256": depth_sha,
            "image_width": m.image_width,
            "image_height": m.image_height,
            "u": m.grasp.u,
            "v": m.grasp.v,
            "theta_deg": m.grasp.theta_deg,
            "angle_bin": m.grasp.angle_bin,
            "world_xyz": list(m.grasp.world_xyz) if m.grasp.world_xyz else None,
            "success": m.success,
            "battery_base": m.battery.base,
            "battery_computer": m.battery.computer,
            "base_pose": list(m.base_pose),
            "ground_truth": m.ground_truth.model_dump() if m.ground_truth else None,
        }

    @staticmethod
    def _ensure_homes_and_robots(db: Session, rows: list[dict], now: float) -> None:
        homes = {r["home_id"] for r in rows}
        robots = {r["robot_id"]: r["home_id"] for r in rows}
        known_homes = set(db.scalars(select(Home.home_id).where(Home.home_id.in_(homes))))
        for home_id in homes - known_homes:
            db.add(Home(home_id=home_id, name=home_id, created_at=now))
        known_robots = {r.robot_id: r for r in db.scalars(select(Robot).where(Robot.robot_id.in_(robots)))}
        for robot_id, home_id in robots.items():
            if robot_id not in known_robots:
                db.add(Robot(robot_id=robot_id, home_id=home_id, first_seen=now))
            elif known_robots[robot_id].home_id is None:
                known_robots[robot_id].home_id = home_id
        db.flush()


def _insert_ignoring_duplicates(db: Session, rows: list[dict]):  # noqa: ANN202 (dialect insert)
    """INSERT ... ON CONFLICT DO NOTHING, so a concurrent writer's copy is harmless."""
    dialect = db.get_bind().dialect.name
    insert = postgresql.insert if dialect == "postgresql" else sqlite.insert
    return insert(Episode).values(rows).on_conflict_do_nothing(index_elements=["episode_id"])
