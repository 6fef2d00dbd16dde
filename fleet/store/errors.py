"""Errors of the coordinator's store (the whole tree: fleet/errors.py).

StoreError                          the store's base
├── BlobStoreError [OSError]        an image could not be written (disk full, permissions); nothing was
│                                   acknowledged (fleet/store/blobs.py)
├── SchemaOutdated [RuntimeError]   the database is at an older schema revision: `fleet db upgrade`
│                                   (fleet/store/schema_version.py)
├── LeaseLost [RuntimeError]        this process no longer holds the lease it acts under; its write was
│                                   not made (fleet/store/leases.py)
├── CurationError [ValueError]      a flag or relabel refused before anything was written: ids unknown
│                                   or ambiguous (`.unknown`, `.ambiguous`), or no reason given
├── ExportError [RuntimeError]      an export that cannot be written there: a folder that holds
│                                   something else, an image missing from the blob store
└── ImportSourceError [ValueError]  the folder holds no Fleet export (fleet/store/importer.py)
"""

from __future__ import annotations

from collections.abc import Sequence

from fleet.errors import FleetError


class StoreError(FleetError):
    """Base of the errors of `fleet.store`."""


class BlobStoreError(StoreError, OSError):
    """The blob store could not write (disk full, permissions); nothing was acknowledged."""


class SchemaOutdated(StoreError, RuntimeError):
    """The database's schema is older than this Fleet's; the message says to run `fleet db upgrade`."""


class LeaseLost(StoreError, RuntimeError):
    """This process no longer holds the lease it acts under; its write was not made."""


class CurationError(StoreError, ValueError):
    """A change refused before anything was written: ids unknown or ambiguous, or no reason."""

    def __init__(self, message: str, *, unknown: Sequence[str] = (), ambiguous: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.unknown = tuple(unknown)
        self.ambiguous = tuple(ambiguous)


class ExportError(StoreError, RuntimeError):
    """The export cannot be written here (a folder that holds something else, a missing image)."""


class ImportSourceError(StoreError, ValueError):
    """The folder holds no Fleet export (neither episodes.jsonl nor data/*.parquet of Fleet's)."""
