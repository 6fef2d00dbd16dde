"""What a fleet writes to disk is its owner's alone, and no received file chooses its own path.

Home camera images, owners' names and keys: the database, the blob store, the agents' outboxes,
model copies and key files are created 0600 in 0700 folders whatever the umask, and a key file
issued again is made 0600 even if it had a loose mode. A model manifest received over the wire
names its weight file; that name is never used to write (or read) outside the model folder.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest
import zenoh
from support.episodes import make_episode

from agent.outbox import Outbox
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.protocol import Ack, AckStatus, Keys, decode, encode
from fleet.protocol.session import zenoh_config
from fleet.security.credentials import FleetCA
from learner.config import ModelConfig
from learner.errors import WeightsError
from learner.networks import RobustGrasp
from learner.weights import load, save, save_received


def _loose(path: Path) -> bool:
    return bool(stat.S_IMODE(path.stat().st_mode) & 0o077)


@pytest.fixture
def open_umask():
    """The most permissive umask a user might have: files would be 0666 and folders 0777."""
    old = os.umask(0)
    yield
    os.umask(old)


def test_the_store_and_an_outbox_are_private(tmp_path: Path, endpoint: str, open_umask: None) -> None:
    data = tmp_path / "coord"
    with (
        Coordinator(CoordinatorConfig(require_consent=False, data_dir=data, listen=[endpoint])),
        zenoh.open(zenoh_config("client", connect=[endpoint])) as client,
    ):
        [reply] = list(client.get(Keys().episodes("r1"), payload=encode(make_episode("r1")), timeout=10.0))
        assert decode(Ack, reply.ok.payload.to_bytes()).status is AckStatus.STORED
        # While it runs: the database's -wal and -shm files exist only then.
        written = list(data.rglob("*"))
        assert any(p.name == "fleet.db-wal" for p in written) and any(
            p.is_file() and "blobs" in p.parts for p in written
        )
        loose = [
            str(p.relative_to(data)) for p in written if _loose(p) and (p.is_file() or "blobs" in p.parts)
        ]
    assert not loose, f"readable by others: {loose}"
    outbox = Outbox(tmp_path / "agent" / "outbox.db")
    outbox.put("e1", b"an image of someone's kitchen")
    assert not _loose(tmp_path / "agent" / "outbox.db") and not _loose(tmp_path / "agent")


def test_a_key_issued_again_is_made_private(tmp_path: Path) -> None:
    ca = FleetCA(tmp_path / "creds")
    ca.init(["127.0.0.1"])
    key = ca.issue("robot", "r1") / "key.pem"
    key.chmod(0o644)
    assert (ca.issue("robot", "r1") / "key.pem") == key and not _loose(key)
    assert not _loose(ca.ca_key) and not _loose(ca.signing_key)


def test_a_received_model_is_written_under_our_names_only(tmp_path: Path, open_umask: None) -> None:
    sent = save(RobustGrasp(ModelConfig(robot_ids=["r1"])), tmp_path / "trainer", "v7")
    manifest = json.loads(sent.read_text()) | {"weights": "../../outside.safetensors"}
    weights = (tmp_path / "trainer" / "v7.safetensors").read_bytes()
    folder = tmp_path / "robot" / "models"
    path = save_received(folder, "v7", json.dumps(manifest), weights)
    assert sorted(p.name for p in folder.iterdir()) == ["v7.json", "v7.safetensors"]
    assert (
        not (tmp_path / "outside.safetensors").exists()
        and not (tmp_path / "robot" / "outside.safetensors").exists()
    )
    assert not _loose(folder) and not any(_loose(p) for p in folder.iterdir())
    load(path, expected_sha256=manifest["sha256"])  # loads what it wrote
    with pytest.raises(WeightsError, match="a file name beside the manifest"):
        evil = folder / "evil.json"
        evil.write_text(json.dumps(manifest))
        load(evil)
    with pytest.raises(WeightsError, match="cannot name a file"):
        save_received(folder, "../v8", json.dumps(manifest), weights)
