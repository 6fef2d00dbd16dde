"""Errors of the agent (the whole tree: fleet/errors.py).

AgentError                       the agent's base
└── DriverNotFound [LookupError] no robot driver of that name: neither a registered `fleet.robots`
                                 entry point nor a module:callable (agent/drivers.py)

The agent imports `fleet.errors` for the base, as it imports `fleet.protocol` for the wire: both
import nothing of the coordinator (docs/architecture.md).
"""

from fleet.errors import FleetError


class AgentError(FleetError):
    """Base of the errors of `agent`."""


class DriverNotFound(AgentError, LookupError):
    """No robot driver by the name given to `fleet agent --driver`."""
