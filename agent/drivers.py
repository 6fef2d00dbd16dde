"""Finding a robot driver by name: entry points in group `fleet.robots`, or `module:callable`.

A driver is a callable `(robot_id, options) -> Robot`. New drivers register an entry point in
their own package; nothing here has to change.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any

from agent.errors import DriverNotFound
from agent.robot import Robot

Driver = Callable[[str, dict[str, Any]], Robot]


def load_driver(name: str) -> Driver:
    if ":" in name:
        module, _, attr = name.partition(":")
        return getattr(importlib.import_module(module), attr)
    found = entry_points(group="fleet.robots", name=name)
    if not found:
        known = sorted(ep.name for ep in entry_points(group="fleet.robots"))
        raise DriverNotFound(
            f"no robot driver {name!r}; registered: {known or 'none'}; or give module:callable"
        )
    return next(iter(found)).load()
