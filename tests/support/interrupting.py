"""Interrupting an export part way, as a crash or Ctrl-C would: from its progress callback."""

from __future__ import annotations

from collections.abc import Callable


class Interrupted(Exception):
    pass


def stop_after(limit: int) -> Callable[[int], None]:
    """A progress callback that interrupts the export once `limit` episodes are written."""
    seen = [0]

    def progress(n: int) -> None:
        seen[0] += n
        if seen[0] >= limit:
            raise Interrupted

    return progress
