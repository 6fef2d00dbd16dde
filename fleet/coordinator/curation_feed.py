"""Curation changes as events: `fleet episodes flag|unflag|relabel` write only the store, and the
viewer knows only what travels over Zenoh; the coordinator tells it, so it marks those episodes.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.schema import CurationEvent, EpisodeRow

EVENT = "episode_curated"


class CurationFeed:
    """Publishes each curation record made since this coordinator started, once, in order."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        publish: Callable[[str, dict], None],
        *,
        every_s: float = 2.0,
        batch: int = 200,
    ) -> None:
        self.sessions = sessions
        self.publish = publish
        self.every_s = every_s
        self.batch = batch
        with sessions() as db:  # what was curated before we started is history, not news
            self._seen = db.scalar(select(func.max(CurationEvent.id))) or 0
        self._next = 0.0

    def tick(self) -> None:
        if time.monotonic() < self._next:
            return
        self._next = time.monotonic() + self.every_s
        with self.sessions() as db:
            rows = db.execute(
                select(CurationEvent, EpisodeRow.robot_id)
                .join(EpisodeRow, EpisodeRow.episode_id == CurationEvent.episode_id, isouter=True)
                .where(CurationEvent.id > self._seen)
                .order_by(CurationEvent.id)
                .limit(self.batch)
            ).all()
        for change, robot_id in rows:
            self.publish(
                EVENT,
                {
                    "episode": change.episode_id,
                    "robot": robot_id,
                    "action": change.action,
                    "by": change.by,
                    "reason": change.reason,
                    "success_after": change.success_after,
                },
            )
            self._seen = change.id
