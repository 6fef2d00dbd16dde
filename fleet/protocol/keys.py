"""Zenoh key expressions of one fleet, all under `fleet/<fleet-id>/`.

| key                      | direction              | what                                   |
| robots/<id>/alive        | agent                  | liveliness token                       |
| robots/<id>/heartbeat    | agent -> coordinator   | battery, state, home, model (~1 Hz)    |
| robots/<id>/episodes     | agent -> coordinator   | a query carrying one episode; the reply is the ack |
| robots/<id>/stored       | coordinator -> viewers | each episode once stored (for viewers) |
| robots/<id>/commands     | coordinator -> agent   | start/stop session, charge, new model  |
| models/<version>         | coordinator queryable  | weight file and manifest               |
| models/current           | coordinator queryable  | manifest of the promoted model         |
| events/<kind>            | coordinator            | training, promotion, session changes   |
| coordinator/status       | coordinator queryable  | its figures, as JSON (readiness probe) |
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from fleet.protocol.errors import ProtocolError
from fleet.protocol.refusals import Refusal

DEFAULT_FLEET_ID = "default"
CURRENT = "current"

# Ids become key-expression chunks, so they may not hold '/', '*', '$', '?', '#' or spaces.
# The whole string must match (fullmatch: a `$` would also let a trailing newline through).
_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def check_id(value: str, what: str = "id") -> str:
    """Return `value` if it is a valid id (robot, home, fleet, session, model version, command);
    raise ProtocolError otherwise. One rule for every id-like field of the protocol."""
    if not isinstance(value, str) or not _ID.fullmatch(value):
        raise ProtocolError(Refusal.BAD_ID, f"{what} {value!r} must match {_ID.pattern}")
    return value


@dataclass(frozen=True)
class Keys:
    """Builds and parses the key expressions of the fleet `fleet_id`."""

    fleet_id: str = DEFAULT_FLEET_ID

    def __post_init__(self) -> None:
        check_id(self.fleet_id, "fleet id")

    @property
    def prefix(self) -> str:
        return f"fleet/{self.fleet_id}"

    def robot(self, robot_id: str, leaf: str) -> str:
        return f"{self.prefix}/robots/{check_id(robot_id, 'robot id')}/{leaf}"

    def alive(self, robot_id: str) -> str:
        return self.robot(robot_id, "alive")

    def heartbeat(self, robot_id: str) -> str:
        return self.robot(robot_id, "heartbeat")

    def episodes(self, robot_id: str) -> str:
        return self.robot(robot_id, "episodes")

    def stored(self, robot_id: str) -> str:
        return self.robot(robot_id, "stored")

    def commands(self, robot_id: str) -> str:
        return self.robot(robot_id, "commands")

    def model(self, version: str) -> str:
        if version == CURRENT:
            raise ProtocolError(Refusal.BAD_ID, f"{CURRENT!r} is reserved for the current model")
        return f"{self.prefix}/models/{check_id(version, 'model version')}"

    @property
    def current_model(self) -> str:
        """Queryable: the manifest of the promoted model (what an agent that was away asks first)."""
        return f"{self.prefix}/models/{CURRENT}"

    def event(self, kind: str) -> str:
        return f"{self.prefix}/events/{check_id(kind, 'event kind')}"

    # Wildcards the coordinator and viewers subscribe to.
    def all_robots(self, leaf: str) -> str:
        return f"{self.prefix}/robots/*/{leaf}"

    @property
    def coordinator_status(self) -> str:
        """Queryable: the coordinator's figures (stored, rejected by reason, ...), as JSON."""
        return f"{self.prefix}/coordinator/status"

    @property
    def all_models(self) -> str:
        return f"{self.prefix}/models/*"

    @property
    def all_events(self) -> str:
        return f"{self.prefix}/events/**"

    def robot_id_of(self, key: str) -> str:
        """The robot id in a `robots/<id>/...` key; ProtocolError for any other key."""
        parts = str(key).split("/")
        if len(parts) < 5 or parts[:2] != ["fleet", self.fleet_id] or parts[2] != "robots":
            raise ProtocolError(Refusal.BAD_KEY, f"{key!r} is not a robot key of fleet {self.fleet_id!r}")
        return check_id(parts[3], "robot id")
