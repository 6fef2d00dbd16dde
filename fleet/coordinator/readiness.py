"""Whether the coordinator can do its work now, beyond its worker threads being alive.

`Coordinator.problems()` is the one verdict that `/readyz`, the `coordinator/status` query and
`fleet status --connect` all report. Its parts here: the store takes writes (proved every few
seconds by a probe thread, so that a hung database shows as a stalled probe rather than as a
readiness request that hangs), the Zenoh router is open (or, for a coordinator that joins
routers, at least one is reachable), and the leases this process competes for were renewed
within their time to live (a holder that cannot renew is about to lose its lease).
"""

from __future__ import annotations

import os
import threading
import uuid
from collections.abc import Callable
from pathlib import Path

import zenoh
from sqlalchemy import false, update
from sqlalchemy.orm import Session, sessionmaker

from fleet.coordinator.workers import Worker
from fleet.store.schema import Rejection

# A probe every 2 s; one that has not come round for 10 s is stuck (busy_timeout is 30 s).
PROBE_EVERY_S = 2.0
PROBE_STALL_S = 10.0


class StoreProbe:
    """Proves that the database and the blob folder take writes, changing nothing in either."""

    def __init__(
        self, sessions: sessionmaker[Session], blob_root: Path, every_s: float = PROBE_EVERY_S
    ) -> None:
        self.sessions = sessions
        self.blob_root = Path(blob_root)
        self.every_s = every_s
        self._error: str | None = None
        self._stop = threading.Event()
        self.worker = Worker("store-probe", self._loop, stall_s=PROBE_STALL_S)

    def start(self) -> None:
        self.worker.start()

    def stop(self) -> None:
        self._stop.set()
        self.worker.join(timeout=10)

    def probe(self) -> None:
        """A write transaction that matches no row (SQLite takes its write lock for it; a
        read-only PostgreSQL refuses it), and a one-byte file in the blob folder, removed."""
        with self.sessions.begin() as db:
            db.execute(update(Rejection).where(false()).values(count=Rejection.count))
        path = self.blob_root / f".probe-{uuid.uuid4().hex}.tmp"
        try:
            with open(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600), "wb") as f:
                f.write(b"\0")
        finally:
            path.unlink(missing_ok=True)

    def _loop(self, beat: Callable[[], None]) -> None:
        while True:
            try:
                self.probe()
                self._error = None
            except Exception as exc:  # the verdict, not a dead probe
                self._error = f"{type(exc).__name__}: {(str(exc).splitlines() or [''])[0][:200]}"
            beat()
            if self._stop.wait(self.every_s):
                return

    def problems(self) -> list[str]:
        failing = [f"the store takes no writes: {self._error}"] if self._error is not None else []
        return self.worker.problems() + failing


def router_problems(session: zenoh.Session, joining: list[str]) -> list[str]:
    """The embedded router's session is open; a joining coordinator reaches one of its routers."""
    if session.is_closed():
        return ["the Zenoh session is closed"]
    if joining and not session.info.routers_zid():
        return [f"no Zenoh router reachable at {', '.join(joining)}"]
    return []


def lease_problems(wanted: list[str], renewed_ago_s: float, lease_s: float) -> list[str]:
    """The leases this process competes for were taken or renewed within their time to live."""
    if wanted and renewed_ago_s > lease_s:
        return [
            f"the {', '.join(wanted)} lease(s) were last renewed {renewed_ago_s:.0f} s ago "
            f"(they expire after {lease_s:g} s)"
        ]
    return []
