"""Per-robot rate limits: a token bucket per robot, so one robot cannot crowd out the fleet.

A robot grasps about once every 30 s; the default allows far more (an outbox draining after a
network cut) while a runaway or hostile client is refused at once, counted, and never buffered.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass


@dataclass
class _Bucket:
    tokens: float
    at: float


class RateLimiter:
    def __init__(self, rate_per_s: float, burst: float, *, max_robots: int = 100_000) -> None:
        self.rate = rate_per_s
        self.burst = burst
        self.max_robots = max_robots
        self.refused = 0
        self._buckets: dict[str, _Bucket] = {}
        self._lock = threading.Lock()

    def allow(self, robot_id: str, now: float | None = None) -> bool:
        """Take one token from the robot's bucket; False (and counted) when it is empty."""
        now = time.monotonic() if now is None else now
        with self._lock:
            bucket = self._buckets.get(robot_id)
            if bucket is None:
                if len(self._buckets) >= self.max_robots:  # bounded: forget the idlest half
                    for rid, _ in sorted(self._buckets.items(), key=lambda kv: kv[1].at)[
                        : self.max_robots // 2
                    ]:
                        del self._buckets[rid]
                bucket = self._buckets[robot_id] = _Bucket(self.burst, now)
            bucket.tokens = min(self.burst, bucket.tokens + (now - bucket.at) * self.rate)
            bucket.at = now
            if bucket.tokens < 1.0:
                self.refused += 1
                return False
            bucket.tokens -= 1.0
            return True
