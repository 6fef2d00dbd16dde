"""The tests' fixtures: a PostgreSQL server for the run, a store URL per backend, a free endpoint
per test, and `fleet` subprocesses stopped when their test ends. The helpers they use live in the
support package (tests/support/), which is what tests import: never this file."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from support.pg_server import PostgresServer, binaries
from support.ports import free_port
from support.processes import Processes


def pytest_configure(config: pytest.Config) -> None:
    """Under pytest-xdist (`make test` runs two tests at a time on two cores), each test and every
    process it starts computes on one thread: two workers at torch's default of a thread per core
    were measured a quarter slower on the learner's tests than two workers of one thread each."""
    if os.environ.get("PYTEST_XDIST_WORKER") and os.environ.setdefault("OMP_NUM_THREADS", "1") == "1":
        import torch

        torch.set_num_threads(1)


@pytest.fixture(scope="session")
def postgres() -> Iterator[PostgresServer]:
    """One PostgreSQL server for the whole run (skipped where PostgreSQL is not installed)."""
    if binaries() is None:
        pytest.skip(
            "PostgreSQL is not installed (make test installs it where it can: apt-get install postgresql)"
        )
    server = PostgresServer(free_port())
    yield server
    server.stop()


@pytest.fixture(params=["sqlite", "postgresql"])
def store_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """The coordinator's store, once on SQLite and once on PostgreSQL (a fresh database each)."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'coord' / 'fleet.db'}"
    return request.getfixturevalue("postgres").new_database()


@pytest.fixture
def endpoint() -> str:
    """A Zenoh endpoint on loopback that no other test uses."""
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Processes]:
    p = Processes(tmp_path)
    yield p
    p.stop_all()
