"""Errors of the coordinator (the whole tree: fleet/errors.py).

CoordinatorError                   the coordinator's base
├── RegistryError [LookupError]    no such model, a tainted one to promote, no earlier one to roll
│                                  back to, none current or too few episodes to calibrate a robot
│                                  into (fleet/coordinator/model_registry.py, fleet/calibration.py)
└── WorkerDied [RuntimeError]      a worker thread died: the process stops, with a non-zero exit, so
                                   that its supervisor restarts it (fleet/coordinator/service.py)

The canary (canary.py, canary_rollout.py) has no error of its own: a candidate it refuses is rolled
back with its reason recorded, not raised, and a bad --canary setting is a ValueError of its config.
"""

from fleet.errors import FleetError


class CoordinatorError(FleetError):
    """Base of the errors of `fleet.coordinator`."""


class RegistryError(CoordinatorError, LookupError):
    """The model registry has no model that fits what was asked for."""


class WorkerDied(CoordinatorError, RuntimeError):
    """A worker thread of the coordinator died: the process stops so that its supervisor restarts it."""
