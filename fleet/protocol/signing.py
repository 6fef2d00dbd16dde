"""Model signatures: the coordinator signs each model it registers; agents verify before loading.

The signature (ed25519) covers the model's version, the sha256 of its weight file and the sha256
of the learner's manifest (its configuration), so neither the weights, nor the file that says
how to build the network, nor the hash a database row records can be changed unnoticed by anyone
who lacks the fleet's signing key.

A promotion is signed too: (version, weights hash, sequence number, kind). The number grows by
one with every promotion or rollback, so an agent that runs record N refuses any record below it:
an old signed model replayed to it (a downgrade) is refused, while a rollback, being a new
record with a higher number, is taken.

A canary record authorizes a model that passed the offline gate for its canary robots alone
(fleet/coordinator/canary_rollout.py): (version, weights hash, sequence number, the canary robots'
ids), under a domain of its own, so it can never pass for a fleet-wide promotion. It takes the
next number of the same counter: once the canary is decided, the promotion of the candidate or the
current model's record issued again is numbered above it, and an agent that took it refuses it
from then on. An agent whose id is not in the list refuses it, so replaying it to another robot
gets that robot nothing. Robot ids cannot hold a comma (fleet/protocol/keys.py), so the list joined
by commas is unambiguous.
"""

from __future__ import annotations

import base64
import hashlib
from collections.abc import Sequence
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import ed25519

from fleet.protocol.errors import SignatureError

_DOMAIN = b"fleet.model-signature/1"
_PROMOTION = b"fleet.model-promotion/1"
_CANARY = b"fleet.model-canary/1"


def signed_bytes(version: str, weights_sha256: str, learner_manifest: str) -> bytes:
    manifest_sha = hashlib.sha256(learner_manifest.encode()).hexdigest()
    return b"\n".join([_DOMAIN, version.encode(), weights_sha256.encode(), manifest_sha.encode()])


def promotion_bytes(version: str, weights_sha256: str, seq: int, kind: str) -> bytes:
    return b"\n".join(
        [_PROMOTION, version.encode(), weights_sha256.encode(), str(int(seq)).encode(), kind.encode()]
    )


def canary_bytes(version: str, weights_sha256: str, seq: int, robots: Sequence[str]) -> bytes:
    return b"\n".join(
        [_CANARY, version.encode(), weights_sha256.encode(), str(int(seq)).encode(), _robot_list(robots)]
    )


def _robot_list(robots: Sequence[str]) -> bytes:
    if not robots:
        raise SignatureError("a canary record names at least one robot")
    return ",".join(sorted(robots)).encode()


class ModelSigner:
    """Holds the fleet's private signing key (coordinator side)."""

    def __init__(self, key_file: Path) -> None:
        key = serialization.load_pem_private_key(Path(key_file).read_bytes(), password=None)
        if not isinstance(key, ed25519.Ed25519PrivateKey):
            raise SignatureError(f"{key_file} is not an ed25519 private key")
        self._key = key

    def sign(self, version: str, weights_sha256: str, learner_manifest: str) -> str:
        return base64.b64encode(
            self._key.sign(signed_bytes(version, weights_sha256, learner_manifest))
        ).decode()

    def sign_promotion(self, version: str, weights_sha256: str, seq: int, kind: str) -> str:
        return base64.b64encode(self._key.sign(promotion_bytes(version, weights_sha256, seq, kind))).decode()

    def sign_canary(self, version: str, weights_sha256: str, seq: int, robots: Sequence[str]) -> str:
        return base64.b64encode(self._key.sign(canary_bytes(version, weights_sha256, seq, robots))).decode()


class ModelVerifier:
    """Holds the fleet's public signing key (agent side)."""

    def __init__(self, public_file: Path) -> None:
        key = serialization.load_pem_public_key(Path(public_file).read_bytes())
        if not isinstance(key, ed25519.Ed25519PublicKey):
            raise SignatureError(f"{public_file} is not an ed25519 public key")
        self._key = key

    def verify(self, signature: str | None, version: str, weights_sha256: str, learner_manifest: str) -> None:
        """Return if the signature is valid; raise SignatureError otherwise (also when it is missing)."""
        if not signature:
            raise SignatureError(f"model {version} is not signed")
        try:
            self._key.verify(
                base64.b64decode(signature, validate=True),
                signed_bytes(version, weights_sha256, learner_manifest),
            )
        except (InvalidSignature, ValueError) as exc:
            raise SignatureError(
                f"model {version}: the signature does not match its weights and manifest"
            ) from exc

    def verify_promotion(
        self, signature: str | None, version: str, weights_sha256: str, seq: int, kind: str
    ) -> None:
        """Return if the promotion record's signature is valid; raise SignatureError otherwise."""
        if not signature:
            raise SignatureError(f"the promotion of model {version} is not signed")
        try:
            self._key.verify(
                base64.b64decode(signature, validate=True),
                promotion_bytes(version, weights_sha256, seq, kind),
            )
        except (InvalidSignature, ValueError) as exc:
            raise SignatureError(f"model {version}: the promotion record's signature does not match") from exc

    def verify_canary(
        self, signature: str | None, version: str, weights_sha256: str, seq: int, robots: Sequence[str]
    ) -> None:
        """Return if the canary record's signature is valid for these robots; raise SignatureError if not."""
        if not signature:
            raise SignatureError(f"the canary record of model {version} is not signed")
        try:
            self._key.verify(
                base64.b64decode(signature, validate=True), canary_bytes(version, weights_sha256, seq, robots)
            )
        except (InvalidSignature, ValueError) as exc:
            raise SignatureError(f"model {version}: the canary record's signature does not match") from exc
