"""`fleet` subprocesses for the tests, each stopped when its test ends (the `procs` fixture)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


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
        # tests/ on the path: a subprocess agent may load a driver from the support package.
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
