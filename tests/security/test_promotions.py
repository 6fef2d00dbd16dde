"""Only the promoted model is served, and an agent never goes back to an older promotion.

Every promotion and rollback takes the next number of a signed promotion record. A rejected,
retired or tainted model is not served at all; an agent that runs record N refuses a record
below N (an old signed model replayed to it), and takes a rollback, which is a new record.
"""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from agent.model_updates import ModelUpdater
from fleet.coordinator.model_push import wire_manifest
from fleet.coordinator.model_registry import ModelRegistry
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.protocol import Keys, ModelFile, ModelManifest, decode
from fleet.protocol.session import zenoh_config
from fleet.protocol.signing import ModelSigner, ModelVerifier
from fleet.security.credentials import FleetCA
from fleet.store.schema import Model
from learner.config import ModelConfig
from learner.networks import RobustGrasp
from learner.weights import save

KEYS = Keys()


def _models(folder: Path, registry: ModelRegistry, *versions: str) -> None:
    for v in versions:
        registry.register(save(RobustGrasp(ModelConfig(robot_ids=["r1"])), folder, v))


def _fetch(client: zenoh.Session, version: str) -> tuple[ModelManifest | None, str]:
    [reply] = list(client.get(KEYS.model(version), timeout=10.0))
    if reply.ok is None:
        return None, reply.err.payload.to_string()
    return decode(ModelFile, reply.ok.payload.to_bytes(), max_bytes=64 << 20).manifest, ""


def test_only_the_promoted_model_is_served_with_its_promotion_number(tmp_path: Path, endpoint: str) -> None:
    with (
        Coordinator(CoordinatorConfig(require_consent=False, data_dir=tmp_path, listen=[endpoint])) as c,
        zenoh.open(zenoh_config("client", connect=[endpoint])) as client,
    ):
        _models(tmp_path / "models", c.registry, "v1", "v2")
        assert "no model promoted" in _fetch(client, "v1")[1]
        c.registry.promote("v1")
        manifest, _ = _fetch(client, "v1")
        assert (manifest.promotion_seq, manifest.promotion_kind) == (1, "promote")
        assert "not the promoted one" in _fetch(client, "v2")[1]
        c.registry.promote("v2")
        assert _fetch(client, "v1")[0] is None and _fetch(client, "v2")[0].promotion_seq == 2
        assert c.registry.rollback() == "v1"
        manifest, _ = _fetch(client, "v1")
        assert (manifest.promotion_seq, manifest.promotion_kind) == (3, "rollback")
        assert "not the promoted one" in _fetch(client, "v2")[1]


def _signed(path: Path, signer: ModelSigner, seq: int, kind: str) -> ModelFile:
    """What the coordinator serves for the model saved at `path` under promotion `seq`."""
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
    row.promotion_signature = signer.sign_promotion(m["version"], m["sha256"], seq, kind)
    return ModelFile(
        manifest=wire_manifest(row), learner_manifest=text, weights=(path.parent / m["weights"]).read_bytes()
    )


def test_an_agent_refuses_a_replayed_older_promotion_and_takes_a_rollback(tmp_path: Path) -> None:
    ca = FleetCA(tmp_path / "creds")
    ca.init(["127.0.0.1"])
    signer, verifier = ModelSigner(ca.signing_key), ModelVerifier(ca.signing_public)
    v1 = save(RobustGrasp(ModelConfig(robot_ids=["r1"])), tmp_path / "trainer", "v1")
    v2 = save(RobustGrasp(ModelConfig(robot_ids=["r1"])), tmp_path / "trainer", "v2")
    updater = ModelUpdater(
        None, tmp_path / "robot", lambda policy: None, verifier=verifier
    )  # the checks need no link
    first, second = _signed(v1, signer, 1, "promote"), _signed(v2, signer, 2, "promote")
    assert updater.refusal("v1", first) is None
    updater.accept(first.manifest)
    assert updater.refusal("v2", second) is None
    updater.accept(second.manifest)
    assert "a downgrade" in updater.refusal("v1", first), "the old signed model, replayed"
    assert updater.refusal("v1", _signed(v1, signer, 3, "rollback")) is None
    # A record whose number was changed no longer matches its signature.
    forged = first.model_copy(update={"manifest": first.manifest.model_copy(update={"promotion_seq": 9})})
    assert "promotion record's signature does not match" in updater.refusal("v1", forged)
    unsigned = first.model_copy(
        update={
            "manifest": first.manifest.model_copy(update={"promotion_seq": 9, "promotion_signature": None})
        }
    )
    assert "is not signed" in updater.refusal("v1", unsigned)
    # The number survives a restart of the agent.
    assert ModelUpdater(None, tmp_path / "robot", lambda policy: None, verifier=verifier).accepted_seq == 2
