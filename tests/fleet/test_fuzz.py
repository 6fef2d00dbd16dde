"""Property-based fuzzing of the decoders: whatever arrives, the answer is a valid message or a
ProtocolError with a reason, never another exception."""

from __future__ import annotations

import msgpack
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from episodes import make_episode, make_heartbeat
from fleet.protocol import Ack, Command, Decoder, Episode, Event, Heartbeat, ModelManifest, ProtocolError, encode

KINDS = [Episode, Heartbeat, Command, Ack, ModelManifest, Event]
VALID_EPISODE = msgpack.unpackb(encode(make_episode()))
VALID_HEARTBEAT = msgpack.unpackb(encode(make_heartbeat()))

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(2**63), max_value=2**64 - 1), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=40), st.binary(max_size=200),
)
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=12), inner, max_size=5)), max_leaves=20)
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


def _paths(d: dict, prefix: list[str] = []) -> list[list[str]]:  # noqa: B006 (read only)
    out = []
    for k, v in d.items():
        out.append(prefix + [k])
        if isinstance(v, dict):
            out += _paths(v, prefix + [k])
    return out


@FUZZ
@given(st.sampled_from(_paths(VALID_EPISODE)), values, st.booleans())
def test_mutated_episodes(path: list[str], value: object, delete: bool) -> None:
    _refused_or_valid(Episode, msgpack.packb(_mutate(VALID_EPISODE, path, value, delete), use_bin_type=True))


@FUZZ
@given(st.sampled_from(_paths(VALID_HEARTBEAT)), values, st.booleans())
def test_mutated_heartbeats(path: list[str], value: object, delete: bool) -> None:
    _refused_or_valid(Heartbeat, msgpack.packb(_mutate(VALID_HEARTBEAT, path, value, delete), use_bin_type=True))
