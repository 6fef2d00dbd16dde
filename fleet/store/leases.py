"""Leases: a role held by one coordinator process at a time, taken over when its holder dies.

Several coordinator processes may share one database (ingest scales out); the scheduler, the
trainer and the model pushes must still run exactly once. The holder renews its lease every tick;
a lease not renewed within `ttl_s` is free for another process. Each take or renewal is a single
conditional UPDATE (or an INSERT that loses to a concurrent one), atomic on SQLite and PostgreSQL.

Two rules keep two holders from acting at once. Time is the database's clock, never a host's
(a host whose clock runs ahead would see every lease expired). And every take-over increments the
lease's fencing token: a holder's writes call `fence(db)` inside their own transaction, which
fails (LeaseLost) unless the lease is still this holder's, with the token it took, and unexpired,
so a round that outlasts the TTL, or a holder that was replaced while it paused, writes nothing.
"""

from __future__ import annotations

from sqlalchemy import case, delete, func, literal, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.errors import LeaseLost
from fleet.store.schema import Lease


def database_now(db: Session) -> float:
    """Seconds since the epoch on the database's clock (for SQLite, its host's: it is embedded)."""
    if db.get_bind().dialect.name == "postgresql":
        return float(db.scalar(select(func.extract("epoch", func.clock_timestamp()))))
    return float(db.scalar(select((func.julianday(literal("now")) - 2440587.5) * 86400.0)))


class LeaseKeeper:
    def __init__(self, sessions: sessionmaker[Session], name: str, holder: str, ttl_s: float = 5.0) -> None:
        self.sessions = sessions
        self.name = name
        self.holder = holder
        self.ttl_s = ttl_s
        # The fencing token of this holder's current tenure (None: not held).
        self.token: int | None = None

    def acquire(self) -> bool:
        """Take or renew the lease; True while this process holds it."""
        with self.sessions.begin() as db:
            now = database_now(db)
            taken = db.execute(
                update(Lease)
                .where(Lease.name == self.name, (Lease.holder == self.holder) | (Lease.expires_at < now))
                .values(
                    holder=self.holder,
                    expires_at=now + self.ttl_s,
                    acquired_at=case((Lease.holder == self.holder, Lease.acquired_at), else_=now),
                    token=case((Lease.holder == self.holder, Lease.token), else_=Lease.token + 1),
                )
                .execution_options(synchronize_session=False)
            ).rowcount
            if taken:
                self.token = db.scalar(select(Lease.token).where(Lease.name == self.name))
                return True
        try:
            with self.sessions.begin() as db:
                now = database_now(db)
                db.add(
                    Lease(
                        name=self.name,
                        holder=self.holder,
                        expires_at=now + self.ttl_s,
                        acquired_at=now,
                        token=1,
                    )
                )
            self.token = 1
            return True
        except IntegrityError:  # someone holds it (or took it a moment ago)
            self.token = None
            return False

    def fence(self, db: Session) -> None:
        """Raise LeaseLost unless this process still holds the lease, in the tenure it took.

        Call it inside the transaction whose writes act under the lease, before committing: on
        PostgreSQL it share-locks the lease row, so a take-over waits for this transaction; on
        SQLite the one writer orders them.
        """
        query = select(Lease.token, Lease.expires_at).where(
            Lease.name == self.name, Lease.holder == self.holder
        )
        if db.get_bind().dialect.name == "postgresql":
            query = query.with_for_update(read=True)
        row = db.execute(query).first()
        if self.token is None or row is None or row.token != self.token or row.expires_at < database_now(db):
            self.token = None
            raise LeaseLost(f"the {self.name} lease is no longer held by {self.holder}")

    def release(self) -> None:
        with self.sessions.begin() as db:
            db.execute(delete(Lease).where(Lease.name == self.name, Lease.holder == self.holder))
        self.token = None

    def holder_now(self) -> str | None:
        with self.sessions() as db:
            row = db.get(Lease, self.name)
            return row.holder if row is not None and row.expires_at >= database_now(db) else None
