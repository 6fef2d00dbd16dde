"""Zenoh session configuration shared by every process of the fleet.

Multicast scouting is always off: processes find each other through explicit endpoints, so a test
on one port never meets a test on another, and nothing leaks onto a home's network.
"""

from __future__ import annotations

import json

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def zenoh_config(mode: str, *, listen: list[str] = (), connect: list[str] = (), connect_timeout_ms: int | None = None) -> zenoh.Config:
    """A Zenoh config: `mode` is "router", "peer" or "client"."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
        config.insert_json5("connect/retry", json.dumps({"period_init_ms": 200, "period_max_ms": 2000, "period_increase_factor": 2}))
    if connect_timeout_ms is not None:
        config.insert_json5("connect/timeout_ms", json.dumps(connect_timeout_ms))
    return config
