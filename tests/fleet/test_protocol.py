"""The wire protocol: round trips, and every kind of bad input refused with its reason."""

from __future__ import annotations

from pathlib import Path

import msgpack
import numpy as np
import pytest
from support.episodes import make_episode, make_heartbeat

from fleet.protocol import (
    Ack,
    AckStatus,
    Command,
    CommandKind,
    Decoder,
    Episode,
    Heartbeat,
    Keys,
    ModelManifest,
    ProtocolError,
    Refusal,
    decode,
    encode,
)
from fleet.protocol.messages import encode_png


def test_episode_round_trip_is_exact() -> None:
    episode = make_episode()
    assert decode(Episode, encode(episode)) == episode


@pytest.mark.parametrize(
    "message",
    [
        make_heartbeat(),
        Ack(episode_id="x", status=AckStatus.STORED),
        Command(command_id="c1", robot_id="r1", kind=CommandKind.START_SESSION, time=1.0, target_grasps=5),
        ModelManifest(
            version="v1",
            sha256="0" * 64,
            size_bytes=10,
            created_at=1.0,
            backbone="small",
            metrics={"acc": 0.7},
        ),
    ],
)
def test_other_messages_round_trip(message) -> None:
    assert decode(type(message), encode(message)) == message


def _mutated(change) -> bytes:
    data = msgpack.unpackb(encode(make_episode()))
    change(data)
    return msgpack.packb(data, use_bin_type=True)


def _set(path: str, value: object):
    def change(data: dict) -> None:
        *parents, leaf = path.split(".")
        for p in parents:
            data = data[p]
        data[leaf] = value

    return change


def _delete(field: str):
    return lambda data: data.pop(field)


BAD = {
    "bad schema version": (_set("schema", "fleet.episode/99"), "bad_schema"),
    "missing field": (_delete("success"), "missing_field"),
    "wrong type": (_set("time", "yesterday"), "wrong_type"),
    "bool as int": (_set("success", 1), "wrong_type"),
    "unknown field": (_set("extra", 1), "unknown_field"),
    "NaN": (_set("battery.base", float("nan")), "not_finite"),
    "infinity": (_set("time", float("inf")), "not_finite"),
    "battery above 1": (_set("battery.computer", 1.2), "out_of_range"),
    "battery below 0": (_set("battery.base", -0.1), "out_of_range"),
    "pixel outside the image": (_set("grasp.u", 64.0), "out_of_range"),
    "negative pixel": (_set("grasp.v", -1.0), "out_of_range"),
    "angle bin out of range": (_set("grasp.angle_bin", 18), "out_of_range"),
    "image does not decode": (_set("image_png", b"\x89PNG not really"), "bad_image"),
    "image has the wrong shape": (
        _set("image_png", encode_png(np.zeros((32, 64, 3), np.uint8))),
        "bad_image",
    ),
    "grey image": (_set("image_png", encode_png(np.zeros((64, 64), np.uint16))), "bad_image"),
    "bad episode id": (_set("episode_id", "not-a-uuid-but-thirty-six-chars-long"), "invalid_value"),
    "robot id with a slash": (_set("robot_id", "r1/../r2"), "bad_id"),
}


@pytest.mark.parametrize("name", BAD)
def test_bad_episode_refused_with_reason(name: str) -> None:
    change, reason = BAD[name]
    decoder = Decoder()
    with pytest.raises(ProtocolError) as caught:
        decoder.decode(Episode, _mutated(change))
    assert caught.value.reason == reason, caught.value
    assert decoder.rejected.snapshot() == {reason: 1}


def test_not_msgpack_and_not_a_map() -> None:
    decoder = Decoder()
    for payload, reason in [
        (b"\xc1\xc1garbage", "not_msgpack"),
        (msgpack.packb([1, 2]), "not_a_map"),
        (b"", "not_msgpack"),
    ]:
        with pytest.raises(ProtocolError) as caught:
            decoder.decode(Episode, payload)
        assert caught.value.reason == reason
    assert decoder.rejected.total == 3


def test_oversized_payload_refused_before_parsing() -> None:
    decoder = Decoder(max_bytes=1000)
    with pytest.raises(ProtocolError) as caught:
        decoder.decode(Episode, encode(make_episode()))
    assert caught.value.reason == "oversized"


def test_robot_id_must_match_the_key() -> None:
    decoder = Decoder()
    with pytest.raises(ProtocolError) as caught:
        decoder.decode(Episode, encode(make_episode(robot_id="r2")), key_robot_id="r1")
    assert caught.value.reason == "robot_mismatch"
    assert decoder.decode(Heartbeat, encode(make_heartbeat("r1")), key_robot_id="r1").robot_id == "r1"


def test_keys_build_and_parse() -> None:
    keys = Keys("lab")
    assert keys.episodes("r7") == "fleet/lab/robots/r7/episodes"
    assert keys.robot_id_of("fleet/lab/robots/r7/heartbeat") == "r7"
    with pytest.raises(ProtocolError):
        keys.robot_id_of("fleet/other/robots/r7/heartbeat")
    with pytest.raises(ProtocolError):
        keys.episodes("r*")


def test_fields_left_at_none_are_not_sent_so_older_receivers_still_read_the_message() -> None:
    """An older agent refuses fields it does not know: a model manifest outside a canary must not
    carry `canary_robots` (nor any other new optional field) at all."""
    plain = ModelManifest(version="v1", sha256="0" * 64, size_bytes=1, created_at=1.0, backbone="small")
    raw = msgpack.unpackb(encode(plain))
    assert not {"canary_robots", "promotion_seq", "signature"} & set(raw)
    assert decode(ModelManifest, encode(plain)) == plain
    canary = plain.model_copy(update={"canary_robots": ["r1"]})
    assert msgpack.unpackb(encode(canary))["canary_robots"] == ["r1"]


@pytest.mark.parametrize("refusal", list(Refusal))
def test_a_refusal_survives_the_wire_as_its_code(refusal: Refusal) -> None:
    """Every code of docs/wire.md goes out as the reason's text and comes back as the same Refusal."""
    ack = Ack(episode_id="e", status=AckStatus.REJECTED, reason=refusal.explain("why: in detail"))
    back = decode(Ack, encode(ack))
    assert back.refusal is refusal and back.reason == f"{refusal.value}: why: in detail"


def test_an_ack_that_is_no_refusal_has_none() -> None:
    assert Ack(episode_id="e", status=AckStatus.STORED).refusal is None
    # A code a newer coordinator sends that this version does not know.
    assert Ack(episode_id="e", status=AckStatus.REJECTED, reason="quota: over the limit").refusal is None


def test_every_refusal_code_is_documented() -> None:
    wire = (Path(__file__).resolve().parents[2] / "docs" / "wire.md").read_text()
    assert [r.value for r in Refusal if f"`{r.value}`" not in wire] == []
