"""Writing episodes exactly once: blobs first (durable), then one transaction per batch.

Ingest is at-least-once from the agents; idempotence by episode id makes it exactly-once in the
store. A batch is one transaction, so the cost of a durable commit (the fsync of the WAL) is paid
once per batch rather than once per episode. The transaction holds the write lock against
forgetting from its start (database.lock_for_writing): consent is read, images put and rows
inserted with no forget in between. An episode must come from the home its robot is on record in.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import NamedTuple

from sqlalchemy import Connection, Engine, select
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.exc import DBAPIError

from fleet.protocol import AckStatus
from fleet.protocol import Episode as EpisodeMessage
from fleet.protocol.refusals import Refusal
from fleet.store.blobs import BlobStore
from fleet.store.consent import COLLECT, consent_problem
from fleet.store.database import lock_for_writing
from fleet.store.schema import EpisodeRow, Home, RobotRow

EPISODES = EpisodeRow.__table__


class Outcome(NamedTuple):
    """What the store decided for one episode: the ack's status and, when it refused it, why."""

    status: AckStatus
    refusal: Refusal | None = None
    detail: str = ""

    @classmethod
    def refused(cls, refusal: Refusal, detail: str) -> Outcome:
        return cls(AckStatus.REJECTED, refusal, detail)

    @property
    def reason(self) -> str:
        """The ack's reason text (docs/wire.md): empty unless refused."""
        return self.refusal.explain(self.detail) if self.refusal is not None else ""


# PostgreSQL's deadlock detected and serialization failure: no episode's fault, and gone when the
# transaction runs again. (Measured: a batch that met the coordinator's other writers in a
# deadlock was stored one by one, met it again alone, and its episode was refused as if at fault.)
TRANSIENT_SQLSTATES = frozenset({"40P01", "40001"})
# Runs of a transaction that meets one of them, the first included, before it raises.
ATTEMPTS = 4


def transient(exc: BaseException) -> bool:
    return isinstance(exc, DBAPIError) and getattr(exc.orig, "sqlstate", None) in TRANSIENT_SQLSTATES


class EpisodeStore:
    def __init__(self, engine: Engine, blobs: BlobStore, *, require_consent: bool = False) -> None:
        self.engine = engine
        self.blobs = blobs
        # Refuse episodes of homes whose owner does not (now) consent to collection.
        self.require_consent = require_consent
        insert = postgresql.insert if engine.dialect.name == "postgresql" else sqlite.insert
        # INSERT ... ON CONFLICT DO NOTHING, so a concurrent writer's copy is harmless; one
        # statement for every batch, so SQLAlchemy compiles it once.
        self._insert_episodes = insert(EPISODES).on_conflict_do_nothing(index_elements=["episode_id"])
        self._insert_home = insert(Home.__table__).on_conflict_do_nothing(index_elements=["home_id"])
        self._insert_robot = insert(RobotRow.__table__).on_conflict_do_nothing(index_elements=["robot_id"])
        self._known_homes: set[str] = set()
        self._known_robots: set[str] = set()

    def store_batch(self, episodes: Sequence[EpisodeMessage]) -> list[Outcome]:
        """Store what is new in `episodes`; return an Outcome for each.

        If the database refuses the batch, its episodes are stored one by one: one robot's bad
        field must not fail everyone's batch. An episode refused on its own while others store is
        at fault, and is refused as STORE_REFUSED with the database's reason. If every one
        fails alone, the database itself is failing: that raises, and nothing is acknowledged. A
        failing blob disk (OSError) raises at once: no episode is at fault.
        """
        try:
            return self._store_again_if_transient(episodes)
        except OSError:
            raise
        except Exception as exc:
            if len(episodes) <= 1 or transient(exc):
                raise
        statuses: list[Outcome] = []
        errors: list[Exception] = []
        for episode in episodes:
            try:
                statuses.extend(self._store_again_if_transient([episode]))
            except OSError:
                raise
            except Exception as exc:
                if transient(exc):  # the database's contention, not the episode: nothing acknowledged
                    raise
                errors.append(exc)
                first_line = (str(exc).splitlines() or [""])[0][:200]
                statuses.append(Outcome.refused(Refusal.STORE_REFUSED, f"{type(exc).__name__}: {first_line}"))
        if len(errors) == len(episodes):
            raise errors[0]
        return statuses

    def _store_again_if_transient(self, episodes: Sequence[EpisodeMessage]) -> list[Outcome]:
        """`_store`, run again (up to ATTEMPTS in all, a short growing pause between) while the
        database answers with a deadlock or serialization failure: the standard remedy, since
        PostgreSQL chose this transaction to roll back so that another could go on."""
        for attempt in range(ATTEMPTS):
            try:
                return self._store(episodes)
            except DBAPIError as exc:
                if not transient(exc) or attempt == ATTEMPTS - 1:
                    raise
                time.sleep(0.02 * 2**attempt)
        raise AssertionError("unreachable")

    def _store(self, episodes: Sequence[EpisodeMessage]) -> list[Outcome]:
        """One transaction for the batch.

        Returns only after the transaction has committed; raises (with nothing of this batch
        committed) if the blob store or the database fails. With `require_consent`, the homes'
        consent is read inside the same transaction, under a shared lock of their rows, so a home
        being forgotten at this moment (which locks its row) cannot slip an episode in.
        """
        if not episodes:
            return []
        with self.engine.begin() as db:
            lock_for_writing(db, exclusive=False)
            ids = [e.episode_id for e in episodes]
            known = set(db.scalars(select(EPISODES.c.episode_id).where(EPISODES.c.episode_id.in_(ids))))
            refused = self._without_consent(db, {e.home_id for e in episodes}) if self.require_consent else {}
            homes_of = dict(
                db.execute(
                    select(RobotRow.robot_id, RobotRow.home_id).where(
                        RobotRow.robot_id.in_({e.robot_id for e in episodes}), RobotRow.home_id.is_not(None)
                    )
                ).all()
            )
            statuses: list[Outcome] = []
            new: dict[str, EpisodeMessage] = {}
            for message in episodes:
                registered = homes_of.get(message.robot_id)
                if message.episode_id in known or message.episode_id in new:
                    statuses.append(Outcome(AckStatus.DUPLICATE))
                elif registered is not None and registered != message.home_id:
                    statuses.append(
                        Outcome.refused(
                            Refusal.WRONG_HOME,
                            f"robot {message.robot_id} is registered in home {registered}, "
                            f"not {message.home_id}",
                        )
                    )
                elif message.home_id in refused:
                    statuses.append(Outcome.refused(Refusal.NO_CONSENT, refused[message.home_id]))
                else:
                    statuses.append(Outcome(AckStatus.STORED))
                    new[message.episode_id] = message
            if new:
                # Blobs first: a row is committed only once the images it names are on disk.
                messages = list(new.values())
                digests = self.blobs.put_many(
                    [m.image_png for m in messages]
                    + [m.depth_png for m in messages if m.depth_png is not None]
                )
                images, depth_of = digests[: len(messages)], iter(digests[len(messages) :])
                now = time.time()
                rows = [
                    _row(m, now, image, next(depth_of) if m.depth_png is not None else None)
                    for m, image in zip(messages, images, strict=True)
                ]
                added = self._ensure_homes_and_robots(db, messages, now)
                db.execute(self._insert_episodes, rows)
        if new:  # known only once committed: a transaction rolled back must add them again
            self._known_homes |= added[0]
            self._known_robots |= added[1]
        return statuses

    @staticmethod
    def _without_consent(db: Connection, home_ids: set[str]) -> dict[str, str]:
        """The homes of `home_ids` that do not allow collection now, with why."""
        rows = {
            h.home_id: h
            for h in db.execute(select(Home).where(Home.home_id.in_(home_ids)).with_for_update(read=True))
        }
        problems = {home_id: consent_problem(rows.get(home_id), COLLECT) for home_id in home_ids}
        return {
            home_id: (
                p
                if home_id in rows
                else f"home {home_id} is not registered (fleet homes add, or fleet apply)"
            )
            for home_id, p in problems.items()
            if p
        }

    def _ensure_homes_and_robots(
        self, db: Connection, messages: list[EpisodeMessage], now: float
    ) -> tuple[set[str], set[str]]:
        """Insert the homes and robots of `messages` not yet known; return those (homes, robots)."""
        homes = {m.home_id for m in messages} - self._known_homes
        if homes:
            db.execute(
                self._insert_home, [{"home_id": h, "name": h, "created_at": now, "notes": ""} for h in homes]
            )
        robots = {m.robot_id: m.home_id for m in messages if m.robot_id not in self._known_robots}
        if robots:
            db.execute(self._insert_robot, [_robot_row(r, h, now) for r, h in robots.items()])
            # A robot first seen through its liveliness token has no home yet.
            for robot_id, home_id in robots.items():
                db.execute(
                    RobotRow.__table__.update()
                    .where(RobotRow.robot_id == robot_id, RobotRow.home_id.is_(None))
                    .values(home_id=home_id)
                )
        return homes, set(robots)


def _robot_row(robot_id: str, home_id: str, now: float) -> dict:
    return {
        "robot_id": robot_id,
        "home_id": home_id,
        "first_seen": now,
        "online": False,
        "state": "offline",
        "docked": False,
        "pending_episodes": 0,
    }


def _row(m: EpisodeMessage, now: float, image_sha: str, depth_sha: str | None) -> dict:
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
