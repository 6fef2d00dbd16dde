"""Errors of fleet administration (the whole tree: fleet/errors.py).

AdminError [ValueError]           administration's base, and raised itself where a change to the
│                                 registry of homes is refused: no such home, a home that still
│                                 has episodes or active robots (fleet/admin/roster.py, forget.py)
└── FleetFileError [ValueError]   a fleet file (TOML) or a time that cannot be read: the message says
                                  which home, robot or key (fleet/admin/fleet_file.py)
"""

from fleet.errors import FleetError


class AdminError(FleetError, ValueError):
    """A change to the registry of homes and robots refused before anything was written."""


class FleetFileError(AdminError, ValueError):
    """A fleet file, or a time given on the command line, that does not parse or contradicts itself."""
