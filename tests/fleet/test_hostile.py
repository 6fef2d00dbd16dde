"""Hostile input: no message can stop, poison or fool ingest and presence (docs/reliability.md).

Each case was a defect once: a message that killed the validator thread while the coordinator
reported itself healthy, a batch that one robot's bad field failed for everyone, an image that
declared a huge size, ids with a trailing newline or path separators, a robot that moved itself
to another home.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import cv2
import msgpack
import numpy as np
import pytest
import zenoh
from sqlalchemy import select
from support.episodes import make_episode, make_heartbeat, new_id
from support.waiting import wait_for

from fleet.admin import roster
from fleet.coordinator.presence import PresenceTracker
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.protocol import (
    Ack,
    AckStatus,
    Decoder,
    Episode,
    Heartbeat,
    Keys,
    ProtocolError,
    Refusal,
    decode,
    encode,
)
from fleet.protocol.messages import encode_png
from fleet.protocol.session import zenoh_config
from fleet.store.blobs import BlobStore
from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.store.episodes import EpisodeStore
from fleet.store.schema import RobotRow

VALID = msgpack.unpackb(encode(make_episode()))


def _with(**fields: object) -> bytes:
    return msgpack.packb(VALID | fields, use_bin_type=True)


def _nested_dicts(depth: int) -> dict:
    value: dict = {}
    for _ in range(depth):
        value = {"a": value}
    return value


def _png_declaring(width: int, height: int) -> bytes:
    """A small file whose header claims a `width` x `height` RGB image."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\x00" * 200_000))
        + chunk(b"IEND", b"")
    )


def _bmp(size: int) -> bytes:
    ok, buf = cv2.imencode(".bmp", np.zeros((size, size, 3), np.uint8))
    assert ok
    return buf.tobytes()


HOSTILE = {
    "nested 900 deep": (_with(base_pose=_nested_dicts(900)), "too_deep"),
    # A map of two entries, the second a list in a list in a list ... (0x91: a list of one).
    "a list nested 100,000 deep": (
        b"\x82"
        + msgpack.packb("schema")
        + msgpack.packb("fleet.episode/1")
        + msgpack.packb("x")
        + b"\x91" * 100_000
        + b"\xc0",
        "not_msgpack",
    ),
    "a map of 100,000 keys": (_with(base_pose={str(i): i for i in range(100_000)}), "not_msgpack"),
    "an integer beyond 64 bits' worth of float": (_with(time=2**63), "out_of_range"),
    "an extension type": (
        msgpack.packb(VALID | {"time": msgpack.ExtType(5, b"x")}, use_bin_type=True),
        "not_msgpack",
    ),
    "a PNG declaring 8192x8192": (_with(image_png=_png_declaring(8192, 8192)), "bad_image"),
    "BMP bytes in image_png": (_with(image_png=_bmp(64)), "bad_image"),
    "a 3x3 image": (
        msgpack.packb(
            VALID
            | {
                "image_png": encode_png(np.zeros((3, 3, 3), np.uint8)),
                "image_width": 3,
                "image_height": 3,
                "grasp": VALID["grasp"] | {"u": 1.0, "v": 1.0},
            },
            use_bin_type=True,
        ),
        "out_of_range",
    ),
    "a robot id ending in a newline": (_with(robot_id="r1\n"), "bad_id"),
    "a session id with path separators": (_with(session_id="../../etc"), "bad_id"),
    "a model version with a wildcard": (_with(model_version="m*"), "bad_id"),
    "a home id with a NUL byte": (_with(home_id="home\x00a"), "bad_id"),
}


@pytest.mark.parametrize("name", list(HOSTILE))
def test_the_decoder_refuses_hostile_episodes_with_the_reason(name: str) -> None:
    payload, reason = HOSTILE[name]
    with pytest.raises(ProtocolError) as refused:
        Decoder().decode(Episode, payload)
    assert refused.value.reason == reason, refused.value


def test_heartbeat_counts_beyond_a_database_integer_are_refused() -> None:
    payload = msgpack.packb(
        msgpack.unpackb(encode(make_heartbeat())) | {"pending_episodes": 2**40}, use_bin_type=True
    )
    with pytest.raises(ProtocolError) as refused:
        decode(Heartbeat, payload)
    assert refused.value.reason == "out_of_range"


def test_a_live_coordinator_survives_hostile_deliveries_and_still_stores(
    tmp_path: Path, endpoint: str
) -> None:
    config = CoordinatorConfig(
        require_consent=False, data_dir=tmp_path, listen=[endpoint], episode_rate=1e6, episode_burst=1e6
    )
    with Coordinator(config), zenoh.open(zenoh_config("client", connect=[endpoint])) as client:
        for name, (payload, reason) in HOSTILE.items():
            [reply] = list(client.get(Keys().episodes("r1"), payload=payload, timeout=10.0))
            ack = decode(Ack, reply.ok.payload.to_bytes())
            assert ack.status is AckStatus.REJECTED and ack.reason.startswith(reason), (name, ack)
            client.put(Keys().heartbeat("r1"), payload)  # the same through the heartbeat subscriber
        [reply] = list(
            client.get(Keys().episodes("r1"), payload=encode(make_episode("r1", seed=7)), timeout=10.0)
        )
        assert decode(Ack, reply.ok.payload.to_bytes()).status is AckStatus.STORED
        [status] = list(client.get(Keys().coordinator_status, timeout=5.0))
        figures = json.loads(status.ok.payload.to_bytes())
        assert figures["healthy"] is True and figures["problems"] == [] and figures["stored"] == 1
        probe = subprocess.run(
            [sys.executable, "-m", "fleet", "status", "--data-dir", str(tmp_path), "--connect", endpoint],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert probe.returncode == 0 and "coordinator: healthy" in probe.stdout, probe.stdout + probe.stderr


def test_a_dead_ingest_worker_makes_the_coordinator_unhealthy(tmp_path: Path, endpoint: str) -> None:
    config = CoordinatorConfig(require_consent=False, data_dir=tmp_path, listen=[endpoint])
    with Coordinator(config) as coordinator, zenoh.open(zenoh_config("client", connect=[endpoint])) as client:
        assert coordinator.stats()["healthy"]

        def crash(batch: object) -> object:  # a fault injected where a decoder bug would strike
            raise RuntimeError("injected fault")

        coordinator.ingest._validate = crash
        list(client.get(Keys().episodes("r1"), payload=encode(make_episode("r1")), timeout=1.0))
        wait_for(lambda: not coordinator.stats()["healthy"], 5, "the coordinator to report itself unhealthy")
        [status] = list(client.get(Keys().coordinator_status, timeout=5.0))
        figures = json.loads(status.ok.payload.to_bytes())
        assert figures["healthy"] is False and any(
            "ingest-validate died" in p for p in figures["problems"]
        ), figures
        # `fleet status --connect` says the same, and fails as a readiness probe does.
        probe = subprocess.run(
            [sys.executable, "-m", "fleet", "status", "--data-dir", str(tmp_path), "--connect", endpoint],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert (
            probe.returncode == 3 and "UNHEALTHY" in probe.stdout and "ingest-validate died" in probe.stdout
        ), probe.stdout + probe.stderr


def _store(tmp_path: Path) -> tuple[EpisodeStore, object]:
    engine = open_engine(sqlite_url(tmp_path / "fleet.db"))
    return EpisodeStore(engine, BlobStore(tmp_path / "blobs")), engine


def test_one_bad_episode_does_not_fail_the_others_in_its_batch(tmp_path: Path) -> None:
    store, engine = _store(tmp_path)
    good = [make_episode(f"r{i}", seed=i) for i in range(3)]
    # Past validation (model_construct) on purpose: what the database itself refuses (an integer
    # SQLite cannot hold) must cost this episode alone.
    bad = Episode.model_construct(
        **(make_episode("r9", seed=9).__dict__ | {"episode_id": new_id(), "image_width": 2**70})
    )
    statuses = store.store_batch([good[0], bad, good[1], good[2]])
    assert [v.status for v in statuses] == [
        AckStatus.STORED,
        AckStatus.REJECTED,
        AckStatus.STORED,
        AckStatus.STORED,
    ]
    assert statuses[1].refusal is Refusal.STORE_REFUSED
    assert statuses[1].reason.startswith("store_refused: OverflowError")
    engine.dispose()


def test_one_bad_heartbeat_does_not_fail_the_others_in_its_batch(tmp_path: Path) -> None:
    engine = open_engine(sqlite_url(tmp_path / "fleet.db"))
    tracker = PresenceTracker(session_factory(engine), Keys(), Decoder(), require_consent=False)
    bad = Heartbeat.model_construct(**(make_heartbeat("r2").__dict__ | {"pending_episodes": 2**70}))
    tracker.write([make_heartbeat("r1"), bad, make_heartbeat("r3")])
    with session_factory(engine)() as db:
        assert sorted(db.scalars(select(RobotRow.robot_id))) == ["r1", "r3"]
    assert (tracker.heartbeats, tracker.errors) == (2, 1)
    engine.dispose()


def test_a_robot_cannot_move_itself_to_another_home(tmp_path: Path, endpoint: str) -> None:
    """r2 is registered in home-2; its driver says home-1. Its episodes are refused, counted, and
    its heartbeats leave it in home-2."""
    data = tmp_path / "coord"
    engine = open_engine(sqlite_url(data / "fleet.db"))
    roster.apply(session_factory(engine), roster.simulated_fleet({"r1": "home-1", "r2": "home-2"}))
    engine.dispose()
    with (
        Coordinator(CoordinatorConfig(data_dir=data, listen=[endpoint])) as coordinator,
        zenoh.open(zenoh_config("client", connect=[endpoint])) as client,
    ):
        wait_for(lambda: "control" in coordinator.holds, 5, "the control lease")
        for _ in range(3):
            client.put(Keys().heartbeat("r2"), encode(make_heartbeat("r2", home_id="home-1")))
        [reply] = list(
            client.get(
                Keys().episodes("r2"), payload=encode(make_episode("r2", home_id="home-1")), timeout=10.0
            )
        )
        ack = decode(Ack, reply.ok.payload.to_bytes())
        assert ack.status is AckStatus.REJECTED and ack.reason.startswith(
            "wrong_home: robot r2 is registered in home home-2"
        ), ack
        [reply] = list(
            client.get(
                Keys().episodes("r2"),
                payload=encode(make_episode("r2", home_id="home-2", seed=1)),
                timeout=10.0,
            )
        )
        assert decode(Ack, reply.ok.payload.to_bytes()).status is AckStatus.STORED
        wait_for(lambda: coordinator.presence.heartbeats >= 3, 5, "the heartbeats to be written")
        with coordinator.db() as db:
            assert db.get(RobotRow, "r2").home_id == "home-2"
        assert (
            coordinator.decoder.rejected.snapshot().get("wrong_home", 0) >= 4
        )  # one episode, three heartbeats
