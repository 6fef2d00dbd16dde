"""The base of every error Fleet raises on purpose, and the whole tree, drawn once.

Each package keeps its errors in its own errors.py under a base of its own, and draws its part of
this tree at the top of that file. Every class also keeps the standard-library base it had before
the tree existed (in brackets), so an `except ValueError` written against it still catches it;
`except FleetError` catches all of them, and nothing Fleet did not raise on purpose.

FleetError                             fleet/errors.py              the base; never raised itself
├── WireError                          fleet/protocol/errors.py     the wire protocol's base
│   ├── ProtocolError [ValueError]     fleet/protocol/errors.py     a message to refuse; `.reason`: its code
│   ├── SignatureError [ValueError]    fleet/protocol/errors.py     a model's signature or record fails
│   └── CredentialsError [ValueError]  fleet/protocol/errors.py     TLS files or a CA folder unusable
├── StoreError                         fleet/store/errors.py        the store's base
│   ├── BlobStoreError [OSError]       fleet/store/errors.py        an image not written (disk full)
│   ├── SchemaOutdated [RuntimeError]  fleet/store/errors.py        an older schema: `fleet db upgrade`
│   ├── LeaseLost [RuntimeError]       fleet/store/errors.py        its lease is gone: the write not made
│   ├── CurationError [ValueError]     fleet/store/errors.py        a curation refused, nothing written
│   ├── ExportError [RuntimeError]     fleet/store/errors.py        an export that cannot be written there
│   └── ImportSourceError [ValueError] fleet/store/errors.py        a folder that holds no Fleet export
├── AdminError [ValueError]            fleet/admin/errors.py        admin's base; a registry change refused
│   └── FleetFileError [ValueError]    fleet/admin/errors.py        a fleet file or time that does not parse
├── CoordinatorError                   fleet/coordinator/errors.py  the coordinator's base
│   ├── RegistryError [LookupError]    fleet/coordinator/errors.py  no such model, or none to go back to
│   └── WorkerDied [RuntimeError]      fleet/coordinator/errors.py  a worker thread died: the process exits
└── AgentError                         agent/errors.py              the agent's base
    └── DriverNotFound [LookupError]   agent/errors.py              no robot driver of that name

LearnerError                           learner/errors.py            the learner's base (not a FleetError)
├── WeightsError                       learner/errors.py            weights or a manifest not to load (hash)
│   └── OutdatedWeightsError           learner/errors.py            an older weight format of ours: retrain
└── DatasetError                       learner/errors.py            episodes not to be read or split as asked

The learner's errors are drawn here too but are no FleetErrors: `learner/` imports nothing of
ours (docs/architecture.md), so it cannot subclass this module's base.

This module imports nothing, so that every package, `agent/` included, may import it.
tests/fleet/test_errors.py checks the drawing against the classes: every class, its module, its
parent and its bracketed base.
"""


class FleetError(Exception):
    """An error Fleet raised on purpose; never raised itself, only as one of the classes above."""
