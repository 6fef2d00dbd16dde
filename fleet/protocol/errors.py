"""Errors of the wire protocol (the whole tree: fleet/errors.py).

WireError                          the wire protocol's base
├── ProtocolError [ValueError]     a message that must be refused; `.reason` is its Refusal, a stable
│                                  code (counted per code), and `.detail` the human explanation (logged)
├── SignatureError [ValueError]    a model's signature, or its promotion or canary record, does not
│                                  verify, or a signing key is not an ed25519 key (fleet/protocol/signing.py)
└── CredentialsError [ValueError]  credentials that cannot serve: a bundle that lacks a file, no fleet
                                   CA, an issue the CA refuses, a plain endpoint where links are TLS
                                   (fleet/protocol/session.py, fleet/security/credentials.py)

SignatureError and CredentialsError are no ProtocolErrors: a receiver counts each ProtocolError by
its `.reason` and carries on, while a bad signature refuses one model and bad credentials stop a
process before it starts; an `except ProtocolError` around a decode must not catch them.
"""

from fleet.errors import FleetError
from fleet.protocol.refusals import Refusal


class WireError(FleetError):
    """Base of the errors of `fleet.protocol`."""


class ProtocolError(WireError, ValueError):
    """A message that does not follow the protocol. Receivers refuse it and carry on."""

    def __init__(self, reason: Refusal, detail: str = "") -> None:
        super().__init__(reason.explain(detail))
        self.reason = reason
        self.detail = detail


class SignatureError(WireError, ValueError):
    """A model, or its promotion or canary record, that must not be loaded: unsigned or tampered with."""


class CredentialsError(WireError, ValueError):
    """Credentials that cannot serve as asked; the message says what is missing or wrong."""
