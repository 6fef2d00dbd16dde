"""The agent's durable outbox: episodes stay on disk until the coordinator acknowledges them.

SQLite with synchronous=FULL: an episode is in the outbox before the agent moves on to the next
grasp, so killing the agent, the coordinator or the network loses nothing. Acknowledged episodes
are deleted; refused ones move to `refused` with the coordinator's reason, for a human to read.
The collection session the robot is in is kept beside its episodes (in the same transaction as
each one), so an agent killed mid-session carries on with it when it restarts.
"""

from __future__ import annotations

import os
import sqlite3
import threading
import time
from pathlib import Path

_SCHEMA = """
CREATE TABLE IF NOT EXISTS pending (
    episode_id TEXT PRIMARY KEY,
    created REAL NOT NULL,
    attempts INTEGER NOT NULL DEFAULT 0,
    payload BLOB NOT NULL
);
CREATE TABLE IF NOT EXISTS session (
    one INTEGER PRIMARY KEY CHECK (one = 1),
    state TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS refused (
    episode_id TEXT PRIMARY KEY,
    refused_at REAL NOT NULL,
    reason TEXT NOT NULL,
    payload BLOB NOT NULL
);
"""


class Outbox:
    def __init__(self, path: Path) -> None:
        path = Path(path)
        # Pending episodes hold home camera images: private (SQLite's -wal and -shm files take
        # the database file's mode).
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        os.close(os.open(path, os.O_WRONLY | os.O_CREAT, 0o600))
        os.chmod(path, 0o600)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(_SCHEMA)

    def put(self, episode_id: str, payload: bytes, session: str | None = None) -> None:
        """Keep an episode; with `session`, also record the session's state after it, atomically."""
        with self._lock:
            self._db.execute("BEGIN")
            self._db.execute(
                "INSERT OR IGNORE INTO pending(episode_id, created, payload) VALUES (?, ?, ?)",
                (episode_id, time.time(), payload),
            )
            if session is not None:
                self._db.execute("INSERT OR REPLACE INTO session(one, state) VALUES (1, ?)", (session,))
            self._db.execute("COMMIT")

    def save_session(self, state: str | None) -> None:
        """Record the current session (JSON), or that there is none."""
        with self._lock:
            if state is None:
                self._db.execute("DELETE FROM session")
            else:
                self._db.execute("INSERT OR REPLACE INTO session(one, state) VALUES (1, ?)", (state,))

    def load_session(self) -> str | None:
        with self._lock:
            row = self._db.execute("SELECT state FROM session").fetchone()
        return row[0] if row else None

    def oldest(self, limit: int) -> list[tuple[str, bytes]]:
        with self._lock:
            return self._db.execute(
                "SELECT episode_id, payload FROM pending ORDER BY created LIMIT ?", (limit,)
            ).fetchall()

    def attempted(self, episode_id: str) -> None:
        with self._lock:
            self._db.execute("UPDATE pending SET attempts = attempts + 1 WHERE episode_id = ?", (episode_id,))

    def acknowledged(self, episode_id: str) -> None:
        with self._lock:
            self._db.execute("DELETE FROM pending WHERE episode_id = ?", (episode_id,))

    def refused(self, episode_id: str, reason: str, *, keep_payload: bool = True) -> None:
        """Move an episode the coordinator will never store to `refused`; without `keep_payload`
        only the record stays (an image from a home that gave no consent is not kept anywhere)."""
        payload = "payload" if keep_payload else "x''"
        with self._lock:
            self._db.execute("BEGIN")
            self._db.execute(
                (
                    f"INSERT OR REPLACE INTO refused SELECT episode_id, ?, ?, {payload} "
                    "FROM pending WHERE episode_id = ?"
                ),
                (time.time(), reason, episode_id),
            )
            self._db.execute("DELETE FROM pending WHERE episode_id = ?", (episode_id,))
            self._db.execute("COMMIT")

    def __len__(self) -> int:
        with self._lock:
            return self._db.execute("SELECT COUNT(*) FROM pending").fetchone()[0]

    def refused_count(self) -> int:
        with self._lock:
            return self._db.execute("SELECT COUNT(*) FROM refused").fetchone()[0]

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def __enter__(self) -> Outbox:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
