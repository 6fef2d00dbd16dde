"""A worker thread that says whether it is alive and making progress.

The coordinator's work happens in a few long-running threads (ingest validation and writing,
presence). A thread that died of an exception, or that stopped coming round its loop (stuck on a
lock, a disk, a database), must not leave the coordinator reporting itself healthy. Each loop calls
`beat()` once a round, and at least every `stall_s` when idle; `problems()` names what is wrong.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger("fleet.workers")

STALL_S = 30.0


class Worker:
    def __init__(
        self, name: str, loop: Callable[[Callable[[], None]], None], stall_s: float = STALL_S
    ) -> None:
        self.name = name
        self.stall_s = stall_s
        self._loop = loop
        self._last_beat = time.monotonic()
        self._error: BaseException | None = None
        self._finished = False
        self._thread = threading.Thread(target=self._run, name=f"fleet-{name}", daemon=True)

    def start(self) -> None:
        self._last_beat = time.monotonic()
        self._thread.start()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    def beat(self) -> None:
        self._last_beat = time.monotonic()

    def _run(self) -> None:
        try:
            self._loop(self.beat)
        except BaseException as exc:
            self._error = exc
            log.critical("worker %s died: %r", self.name, exc, exc_info=exc)
        finally:
            self._finished = True

    @property
    def died(self) -> bool:
        """Ended with an exception (a clean stop is not dying)."""
        return self._error is not None

    def problems(self) -> list[str]:
        if self._error is not None:
            return [f"worker {self.name} died: {type(self._error).__name__}: {self._error}"]
        if self._finished or not self._thread.is_alive():
            return [] if self._finished else [f"worker {self.name} is not running"]
        idle = time.monotonic() - self._last_beat
        if idle > self.stall_s:
            return [f"worker {self.name} has made no progress for {idle:.0f} s"]
        return []
