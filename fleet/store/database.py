"""Opening the coordinator's database: any SQLAlchemy URL, SQLite tuned for durable ingest.

SQLite runs in WAL mode with synchronous=FULL, so a committed (and therefore acknowledged)
episode survives power loss, not only a crash of the process; busy_timeout lets the ingest
writer, heartbeat writer and CLI readers share the file.
"""

from __future__ import annotations

import os
from pathlib import Path

from sqlalchemy import Connection, Engine, Table, create_engine, event, text
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import make_url
from sqlalchemy.engine.interfaces import DBAPIConnection
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import ConnectionPoolEntry

from fleet.store import schema_version

# The store's SQLite file in a coordinator's data folder (--data-dir), where no URL (--db) names
# another database: every process that is given the same folder finds the same store.
STORE_FILE = "fleet.db"


def sqlite_url(path: Path) -> str:
    return f"sqlite:///{path}"


def store_file(data_dir: Path) -> Path:
    """The SQLite file of the store in `data_dir`."""
    return Path(data_dir) / STORE_FILE


def store_url(data_dir: Path, db: str | None = None) -> str:
    """The store's URL: `db` where one is given, otherwise SQLite in `data_dir`."""
    return db or sqlite_url(store_file(data_dir))


def open_engine(url: str, *, create: bool = True) -> Engine:
    """An engine for `url`; for SQLite the parent folder is made and the pragmas set.

    With `create`, an empty database gets the schema; one at an older revision is refused
    (SchemaOutdated: run `fleet db upgrade`).
    """
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        if parsed.database and parsed.database != ":memory:":
            private_file(Path(parsed.database))
        engine = create_engine(url, connect_args={"timeout": 30})
        event.listen(engine, "connect", _sqlite_pragmas)
    else:
        engine = create_engine(url, pool_pre_ping=True)
    if create:
        try:
            schema_version.ensure(engine)
        except BaseException:
            engine.dispose()
            raise
    return engine


def private_file(path: Path) -> None:
    """Create `path` (and its folder) readable by its owner alone, before SQLite opens it.

    A fleet's database names homes and their owners; SQLite gives its -wal and -shm files the
    database file's mode, so making this one 0600 keeps all three private whatever the umask.
    """
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.close(os.open(path, os.O_WRONLY | os.O_CREAT, 0o600))
    os.chmod(path, 0o600)


def _sqlite_pragmas(dbapi_connection: DBAPIConnection, _record: ConnectionPoolEntry) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA synchronous=FULL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA busy_timeout=30000")
    cursor.close()


def session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


# The advisory lock that orders episode writes against forgetting on PostgreSQL ("Fleet").
_BLOB_LOCK = 0x466C656574


def lock_for_writing(db: Connection | Session, *, exclusive: bool) -> None:
    """Order this transaction against forgetting and retention; call it first in the transaction.

    Images are shared by content hash, so a forget that deletes an image no remaining episode
    names must not run between another home's episode finding that image on disk and committing
    its row; nor may an episode of a home being forgotten commit after the forget. Ingest takes
    the lock shared, forget and retention exclusive. SQLite has a single writer: BEGIN IMMEDIATE
    takes it at once (a deferred transaction would read consent before holding it); PostgreSQL
    takes a transaction-scoped advisory lock.
    """
    connection = db.connection() if isinstance(db, Session) else db
    if connection.dialect.name == "sqlite":
        connection.exec_driver_sql("BEGIN IMMEDIATE")
    elif connection.dialect.name == "postgresql":
        fn = "pg_advisory_xact_lock" if exclusive else "pg_advisory_xact_lock_shared"
        connection.execute(text(f"SELECT {fn}(:key)"), {"key": _BLOB_LOCK})


def insert_ignoring_existing(db: Connection | Session, table: Table, rows: list[dict], key: str) -> None:
    """INSERT ... ON CONFLICT (key) DO NOTHING: rows another writer created meanwhile are kept."""
    dialect = (db.get_bind() if isinstance(db, Session) else db).dialect.name
    insert = postgresql.insert if dialect == "postgresql" else sqlite.insert
    db.execute(insert(table).on_conflict_do_nothing(index_elements=[key]), rows)
