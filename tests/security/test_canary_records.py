"""A canary record authorizes a model for the robots it names alone, and never outlives its canary.

The record is signed over (version, weights hash, number, the robots' ids) under a domain of its
own: another robot refuses it, a changed list or a record passed off as a promotion fails its
signature, and once the canary is decided the next record (the current model issued again, or the
candidate's promotion) is numbered above it, so the canary's record replayed is a downgrade.
"""

from __future__ import annotations

import json
from pathlib import Path

from agent.model_updates import ModelUpdater
from fleet.coordinator.model_push import wire_manifest
from fleet.protocol import ModelFile
from fleet.protocol.signing import ModelSigner, ModelVerifier
from fleet.security.credentials import FleetCA
from fleet.store.schema import Model
from learner.config import ModelConfig
from learner.networks import RobustGrasp
from learner.weights import save


def _served(
    path: Path, signer: ModelSigner, seq: int, kind: str, robots: list[str] | None = None
) -> ModelFile:
    """What the coordinator serves for the model at `path` under record `seq` of `kind`."""
    text = path.read_text()
    m = json.loads(text)
    row = Model(
        version=m["version"],
        sha256=m["sha256"],
        manifest=m,
        metrics={},
        signature=signer.sign(m["version"], m["sha256"], text),
        promotion_seq=seq,
        promotion_kind=kind,
    )
    row.promotion_signature = (
        signer.sign_canary(m["version"], m["sha256"], seq, robots)
        if kind == "canary"
        else signer.sign_promotion(m["version"], m["sha256"], seq, kind)
    )
    return ModelFile(
        manifest=wire_manifest(row, robots),
        learner_manifest=text,
        weights=(path.parent / m["weights"]).read_bytes(),
    )


def _with(model: ModelFile, **changes: object) -> ModelFile:
    return model.model_copy(update={"manifest": model.manifest.model_copy(update=changes)})


def test_only_the_named_robots_take_a_canary_record_and_not_once_it_is_decided(tmp_path: Path) -> None:
    ca = FleetCA(tmp_path / "creds")
    ca.init(["127.0.0.1"])
    signer, verifier = ModelSigner(ca.signing_key), ModelVerifier(ca.signing_public)
    v1 = save(RobustGrasp(ModelConfig(robot_ids=["r1"])), tmp_path / "trainer", "v1")
    v2 = save(RobustGrasp(ModelConfig(robot_ids=["r1"])), tmp_path / "trainer", "v2")

    def robot(robot_id: str) -> ModelUpdater:
        return ModelUpdater(
            None, tmp_path / robot_id, lambda policy: None, verifier=verifier, robot_id=robot_id
        )

    canary_robot, other = robot("r1"), robot("r2")
    current = _served(v1, signer, 1, "promote")
    for r in (canary_robot, other):
        r.accept(current.manifest)
    canary = _served(v2, signer, 2, "canary", ["r1", "r3"])
    assert canary.manifest.canary_robots == ["r1", "r3"]
    assert "not this robot" in other.refusal("v2", canary)
    assert canary_robot.refusal("v2", canary) is None
    canary_robot.accept(canary.manifest)
    # A list with another robot added no longer matches its signature.
    widened = _with(canary, canary_robots=["r1", "r2", "r3"])
    assert "canary record's signature does not match" in other.refusal("v2", widened)
    # Passed off as a fleet-wide promotion, the canary's signature is not a promotion's.
    as_promotion = _with(canary, promotion_kind="promote", canary_robots=None)
    assert "promotion record's signature does not match" in other.refusal("v2", as_promotion)
    unsigned = _with(canary, promotion_signature=None)
    assert "is not signed" in canary_robot.refusal("v2", unsigned)
    # Rolled back: the current model's record issued again, above the canary's; the canary robot takes
    # it, and the canary's record replayed to it afterwards is a downgrade.
    back = _served(v1, signer, 3, "rollback")
    assert canary_robot.refusal("v1", back) is None
    canary_robot.accept(back.manifest)
    assert "a downgrade" in canary_robot.refusal("v2", canary)
    # An agent that does not know which robot it is takes no canary record at all.
    anonymous = ModelUpdater(None, tmp_path / "anon", lambda policy: None, verifier=verifier)
    assert "not this robot" in anonymous.refusal("v2", canary)
