"""Model version names: sortable by time, unique enough for one coordinator."""

from __future__ import annotations

import time


def new_version() -> str:
    return time.strftime("m%Y%m%d-%H%M%S") + f"-{int(time.time() * 1000) % 1000:03d}"
