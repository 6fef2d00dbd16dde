"""Sharding deliveries over several ingest workers by the last character of the robot id.

Zenoh sends a query to the nearest *complete* queryable that matches it, and to every matching
non-complete one only when no complete one exists. Worker i of N declares complete queryables
for the robot ids ending in its characters (`robots/$*<c>/episodes`), so each delivery reaches
exactly one worker, and the fleet's robots spread over the workers. Each worker also declares a
non-complete catch-all: while a shard's worker is down its robots' deliveries reach every other
worker's catch-all, and they take them over (the first reply wins; the store is idempotent, so
the others' copies are harmless). A catch-all ignores its own shard's robots, which its complete
queryable already serves.
"""

from __future__ import annotations

import string
from dataclasses import dataclass

from fleet.protocol.keys import Keys

# Every character a robot id may end with (fleet/protocol/keys.py's id pattern).
ID_CHARS = string.ascii_letters + string.digits + "_.-"


@dataclass(frozen=True)
class Shard:
    index: int = 0
    count: int = 1

    def __post_init__(self) -> None:
        if not 0 <= self.index < self.count:
            raise ValueError(f"shard {self.index}/{self.count}: the index must be in 0..{self.count - 1}")

    @classmethod
    def parse(cls, text: str) -> Shard:
        """'i/N', as in `fleet coordinator up --shard 1/4`."""
        try:
            index, count = (int(x) for x in text.split("/"))
        except ValueError as exc:
            raise ValueError(f"shard must be written i/N, like 0/4, not {text!r}") from exc
        return cls(index, count)

    @property
    def chars(self) -> str:
        return "".join(c for c in ID_CHARS if ord(c) % self.count == self.index)

    def owns(self, robot_id: str) -> bool:
        return ord(robot_id[-1]) % self.count == self.index

    def complete_keys(self, keys: Keys) -> list[str]:
        """The key expressions this worker serves as a complete queryable."""
        if self.count == 1:
            return [keys.all_robots("episodes")]
        return [f"{keys.prefix}/robots/$*{c}/episodes" for c in self.chars]
