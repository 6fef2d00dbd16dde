"""The fleet's simulated clock: it can run faster than real time, or only when told to."""

from __future__ import annotations

import time


class SimClock:
    """Seconds of simulated time since `start`.

    With speed > 0 it is `speed` x the wall time elapsed, so robots in separate processes that
    share (start, speed) share one fleet clock. With speed 0 it moves only through `advance`
    (each action's simulated duration), which makes a run exactly reproducible.
    """

    def __init__(self, speed: float = 0.0, start: float = 0.0) -> None:
        self.speed = speed
        self.start = start
        self._wall0 = time.monotonic()
        self._advanced = 0.0

    def now(self) -> float:
        return self.start + self.speed * (time.monotonic() - self._wall0) + self._advanced

    def advance(self, seconds: float) -> None:
        if self.speed == 0:
            self._advanced += seconds
