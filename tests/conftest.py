"""Shared fixtures: a free loopback port per test, data folders, and process helpers."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from pg_server import PostgresServer, binaries

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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


def wait_for(condition: Callable[[], object], timeout: float, what: str, interval: float = 0.05) -> object:
    """Poll `condition` until it is truthy; fail the test with `what` after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout}s waiting for {what}")


class Processes:
    """Starts `fleet` subprocesses and makes sure each is gone when the test ends."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.running: list[subprocess.Popen] = []

    @staticmethod
    def command(*args: str) -> list[str]:
        """The command line of `fleet ARGS` (for a short command the test waits for)."""
        return [sys.executable, "-m", "fleet", *args]

    def fleet(self, name: str, *args: str) -> subprocess.Popen:
        env = dict(os.environ, PYTHONPATH=str(REPO / "tests"), PYTHONUNBUFFERED="1")
        log = open(self.logs / f"{name}.log", "ab")
        proc = subprocess.Popen(
            self.command(*args), stdout=log, stderr=subprocess.STDOUT, env=env, cwd=self.logs
        )
        log.close()
        self.running.append(proc)
        return proc

    def log_of(self, name: str) -> str:
        return (self.logs / f"{name}.log").read_text(errors="replace")

    def stop_all(self) -> None:
        for proc in self.running:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.running:
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Processes]:
    p = Processes(tmp_path)
    yield p
    p.stop_all()
