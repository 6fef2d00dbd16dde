"""Leases: a role held by one coordinator process at a time, taken over when its holder dies.

Several coordinator processes may share one database (ingest scales out); the scheduler, the
trainer and the model pushes must still run exactly once. The holder renews its lease every tick;
a lease not renewed within `ttl_s` is free for another process. Each take or renewal is a single
conditional UPDATE (or an INSERT that loses to a concurrent one), atomic on SQLite and PostgreSQL.
"""

from __future__ import annotations

import time

from sqlalchemy import case, delete, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.schema import Lease


class LeaseKeeper:
    def __init__(self, sessions: sessionmaker[Session], name: str, holder: str, ttl_s: float = 5.0) -> None:
        self.sessions = sessions
        self.name = name
        self.holder = holder
        self.ttl_s = ttl_s

    def acquire(self, now: float | None = None) -> bool:
        """Take or renew the lease; True while this process holds it."""
        now = time.time() if now is None else now
        with self.sessions.begin() as db:
            taken = db.execute(
                update(Lease)
                .where(Lease.name == self.name, (Lease.holder == self.holder) | (Lease.expires_at < now))
                .values(holder=self.holder, expires_at=now + self.ttl_s, acquired_at=case((Lease.holder == self.holder, Lease.acquired_at), else_=now))
                .execution_options(synchronize_session=False)
            ).rowcount
        if taken:
            return True
        try:
            with self.sessions.begin() as db:
                db.add(Lease(name=self.name, holder=self.holder, expires_at=now + self.ttl_s, acquired_at=now))
            return True
        except IntegrityError:  # someone holds it (or took it a moment ago)
            return False

    def release(self) -> None:
        with self.sessions.begin() as db:
            db.execute(delete(Lease).where(Lease.name == self.name, Lease.holder == self.holder))

    def holder_now(self) -> str | None:
        with self.sessions() as db:
            row = db.get(Lease, self.name)
            return row.holder if row is not None and row.expires_at >= time.time() else None
