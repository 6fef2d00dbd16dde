"""Property-based fuzzing of the decoders and of the live ingest path: whatever arrives, the
answer is a valid message or a refusal with a reason, never another exception, never a stall."""

from __future__ import annotations

from collections.abc import Iterator

import msgpack
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sqlalchemy import select
from support.episodes import make_episode, make_heartbeat
from support.ports import free_port

from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.protocol import (
    Ack,
    AckStatus,
    Command,
    Decoder,
    Episode,
    Event,
    Heartbeat,
    Keys,
    ModelFile,
    ModelManifest,
    ProtocolError,
    Refusal,
    decode,
    encode,
)
from fleet.protocol.session import zenoh_config
from fleet.store.schema import EpisodeRow

KINDS = [Episode, Heartbeat, Command, Ack, ModelManifest, ModelFile, Event]
VALID_EPISODE = msgpack.unpackb(encode(make_episode()))
VALID_HEARTBEAT = msgpack.unpackb(encode(make_heartbeat()))

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**64 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=40),
    st.binary(max_size=200),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=12), inner, max_size=5)
    ),
    max_leaves=20,
)
FUZZ = settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _refused_or_valid(kind: type, payload: bytes) -> None:
    decoder = Decoder()
    try:
        message = decoder.decode(kind, payload)
    except ProtocolError as exc:
        assert exc.reason and decoder.rejected.total == 1
    else:
        assert isinstance(message, kind)


@FUZZ
@given(st.binary(max_size=600), st.sampled_from(KINDS))
def test_random_bytes(payload: bytes, kind: type) -> None:
    _refused_or_valid(kind, payload)


@pytest.mark.slow
@FUZZ
@given(values, st.sampled_from(KINDS))
def test_random_msgpack_values(value: object, kind: type) -> None:
    _refused_or_valid(kind, msgpack.packb(value, use_bin_type=True))


def _mutate(base: dict, path: list[str], value: object, delete: bool) -> dict:
    data = msgpack.unpackb(msgpack.packb(base, use_bin_type=True))
    target = data
    for key in path[:-1]:
        if not isinstance(target.get(key), dict):
            return data
        target = target[key]
    if delete:
        target.pop(path[-1], None)
    else:
        target[path[-1]] = value
    return data


def _paths(d: dict, prefix: tuple[str, ...] = ()) -> list[list[str]]:
    out = []
    for k, v in d.items():
        out.append([*prefix, k])
        if isinstance(v, dict):
            out += _paths(v, (*prefix, k))
    return out


@FUZZ
@given(st.sampled_from(_paths(VALID_EPISODE)), values, st.booleans())
def test_mutated_episodes(path: list[str], value: object, delete: bool) -> None:
    _refused_or_valid(Episode, msgpack.packb(_mutate(VALID_EPISODE, path, value, delete), use_bin_type=True))


@pytest.mark.slow
@FUZZ
@given(st.sampled_from(_paths(VALID_HEARTBEAT)), values, st.booleans())
def test_mutated_heartbeats(path: list[str], value: object, delete: bool) -> None:
    _refused_or_valid(
        Heartbeat, msgpack.packb(_mutate(VALID_HEARTBEAT, path, value, delete), use_bin_type=True)
    )


@pytest.fixture(scope="module")
def live_ingest(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Coordinator, zenoh.Session]]:
    """One coordinator for the whole module (hypothesis calls the test thousands of times)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = CoordinatorConfig(
        require_consent=False,
        data_dir=tmp_path_factory.mktemp("fuzz"),
        listen=[endpoint],
        episode_rate=1e6,
        episode_burst=1e6,
    )
    with Coordinator(config) as coordinator, zenoh.open(zenoh_config("client", connect=[endpoint])) as client:
        yield coordinator, client


malformed_episodes = st.one_of(
    st.binary(max_size=400),
    values.map(lambda v: msgpack.packb(v, use_bin_type=True)),
    st.tuples(st.sampled_from(_paths(VALID_EPISODE)), values, st.booleans()).map(
        lambda t: msgpack.packb(_mutate(VALID_EPISODE, *t), use_bin_type=True)
    ),
)


@settings(
    max_examples=2000,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@pytest.mark.slow
@given(malformed_episodes)
def test_ingest_answers_every_malformed_delivery_with_a_reason(
    live_ingest: tuple[Coordinator, zenoh.Session], payload: bytes
) -> None:
    coordinator, client = live_ingest
    [reply] = list(client.get(Keys().episodes("r1"), payload=payload, timeout=10.0))
    assert reply.ok is not None
    ack = decode(Ack, reply.ok.payload.to_bytes())
    assert ack.status is not AckStatus.REJECTED or ack.reason


def test_ingest_still_stores_after_the_fuzzing(live_ingest: tuple[Coordinator, zenoh.Session]) -> None:
    """After whatever the fuzzing sent (here at least one delivery that is not msgpack, so that the
    test stands alone, whichever tests ran before it), a valid episode is still stored."""
    coordinator, client = live_ingest
    [refused] = list(client.get(Keys().episodes("r1"), payload=b"\x00\xc1\xc1", timeout=10.0))
    assert decode(Ack, refused.ok.payload.to_bytes()).refusal is Refusal.NOT_MSGPACK
    [reply] = list(
        client.get(Keys().episodes("r1"), payload=encode(make_episode("r1", seed=12345)), timeout=10.0)
    )
    assert decode(Ack, reply.ok.payload.to_bytes()).status in (AckStatus.STORED, AckStatus.DUPLICATE)
    assert coordinator.decoder.rejected.total > 0


traffic = st.lists(
    st.tuples(
        st.sampled_from(["r1", "r2", "r3"]),
        st.integers(0, 20),
        st.sampled_from(["episode", "heartbeat"]),
        st.integers(0, 2**64 - 1),
    ),
    min_size=1,
    max_size=15,
)
_sent: dict[str, AckStatus] = {}  # over the whole module's store: episode id -> its first ack


@settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(traffic)
def test_generated_traffic_keeps_the_store_exact(
    live_ingest: tuple[Coordinator, zenoh.Session], sends: list[tuple[str, int, str, int]]
) -> None:
    """Heartbeats (some with counts beyond a database integer) and episodes (some sent again)
    through the live store: each episode is stored once and acknowledged STORED once, then
    DUPLICATE; every acknowledged one is in the store; no heartbeat write ever fails."""
    coordinator, client = live_ingest
    for robot, seed, kind, pending in sends:
        if kind == "heartbeat":
            payload = msgpack.packb(
                VALID_HEARTBEAT | {"robot_id": robot, "pending_episodes": pending}, use_bin_type=True
            )
            client.put(Keys().heartbeat(robot), payload)
            continue
        episode = make_episode(robot, seed=seed * 3 + ord(robot[-1]))
        [reply] = list(client.get(Keys().episodes(robot), payload=encode(episode), timeout=10.0))
        ack = decode(Ack, reply.ok.payload.to_bytes())
        expected = AckStatus.DUPLICATE if episode.episode_id in _sent else AckStatus.STORED
        assert ack.status is expected, (ack, episode.episode_id)
        _sent.setdefault(episode.episode_id, ack.status)
    with coordinator.db() as db:
        stored = set(db.scalars(select(EpisodeRow.episode_id)))
    assert set(_sent) <= stored
    assert coordinator.presence.errors == 0
