"""Starting and stopping a local fleet: a coordinator process and agent processes.

Used by `fleet sim up` and `fleet demo`. Every child is a `python -m fleet ...` process with its
log in the run folder; stopping sends SIGTERM (agents finish their grasp and keep their outbox),
then SIGKILL after a grace period.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from fleet.protocol import Keys
from fleet.protocol.session import zenoh_config


@dataclass
class LocalFleet:
    run_dir: Path
    endpoint: str
    fleet_id: str = "default"
    children: dict[str, subprocess.Popen] = field(default_factory=dict)
    _previous_sigterm: Any = field(default=None, init=False, repr=False)

    def _start(self, name: str, args: list[str]) -> subprocess.Popen:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.run_dir / f"{name}.log", "ab")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        proc = subprocess.Popen(
            [sys.executable, "-m", "fleet", *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )
        log.close()
        self.children[name] = proc
        return proc

    def register(self, data_dir: Path, robots: dict[str, str]) -> None:
        """Register simulated robots (id -> home) and their homes, with the simulated owners' consent."""
        from fleet.admin.roster import apply, simulated_fleet
        from fleet.store.database import open_engine, session_factory, store_url

        engine = open_engine(store_url(data_dir))
        try:
            apply(session_factory(engine), simulated_fleet(robots))
        finally:
            engine.dispose()

    def start_coordinator(self, data_dir: Path, extra: list[str] = ()) -> None:
        self._start(
            "coordinator",
            [
                "coordinator",
                "up",
                "--data-dir",
                str(data_dir),
                "--listen",
                self.endpoint,
                "--fleet-id",
                self.fleet_id,
                *extra,
            ],
        )
        self.wait_for_coordinator()

    def wait_for_coordinator(self, timeout: float = 60.0) -> None:
        """Until the coordinator's ingest queryable answers (or its process died)."""
        deadline = time.monotonic() + timeout
        keys = Keys(self.fleet_id)
        while time.monotonic() < deadline:
            proc = self.children.get("coordinator")
            if proc is not None and proc.poll() is not None:
                raise RuntimeError(
                    f"the coordinator exited with {proc.returncode}; see {self.run_dir / 'coordinator.log'}"
                )
            try:
                with zenoh.open(zenoh_config("client", connect=[self.endpoint], connect_timeout_ms=500)) as s:
                    reply = next(iter(s.get(keys.coordinator_status, timeout=2.0)), None)
                    if reply is not None and reply.ok is not None:
                        return
            except zenoh.ZError:
                pass
            time.sleep(0.2)
        raise TimeoutError(f"no coordinator answered on {self.endpoint} within {timeout}s")

    def start_agent(self, robot_id: str, driver: str, options: dict[str, Any], extra: list[str] = ()) -> None:
        self._start(
            robot_id,
            [
                "agent",
                "--robot-id",
                robot_id,
                "--connect",
                self.endpoint,
                "--fleet-id",
                self.fleet_id,
                "--driver",
                driver,
                "--driver-options",
                json.dumps(options),
                "--outbox",
                str(self.run_dir / "agents" / robot_id / "outbox.db"),
                *extra,
            ],
        )

    def start_viewer(self, extra: list[str] = ()) -> None:
        self._start("viewer", ["viewer", "--connect", self.endpoint, "--fleet-id", self.fleet_id, *extra])

    def exited(self) -> dict[str, int]:
        return {name: p.returncode for name, p in self.children.items() if p.poll() is not None}

    def stop(self, grace_s: float = 20.0) -> None:
        """SIGTERM the agents, then the coordinator (so the agents' last episodes get acked)."""
        agents = [p for n, p in self.children.items() if n not in ("coordinator", "viewer")]
        last = [self.children[n] for n in ("viewer", "coordinator") if n in self.children]
        for group in (agents, last):
            for proc in group:
                if proc.poll() is None:
                    proc.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + grace_s
            for proc in group:
                try:
                    proc.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()

    def __enter__(self) -> LocalFleet:
        # A plain `kill` of the process that holds the fleet would end it without unwinding, and
        # its children (own sessions, so no terminal's signal reaches them) would run on: SIGTERM
        # becomes SystemExit here, unless the process already handles it (`fleet sim up` does).
        self._previous_sigterm = None
        if threading.current_thread() is threading.main_thread():
            if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
                self._previous_sigterm = signal.signal(signal.SIGTERM, _exit_on_sigterm)
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.stop()
        finally:
            if self._previous_sigterm is not None:
                signal.signal(signal.SIGTERM, self._previous_sigterm)


def _exit_on_sigterm(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)
