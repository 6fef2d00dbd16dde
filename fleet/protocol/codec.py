"""Encoding messages to bytes (msgpack) and decoding them back with validation.

A receiver wraps every decode in a `Decoder`, which turns any failure into a ProtocolError with a
reason code, counts it and logs it, so that no input can crash or stall the receiving loop.
Decoding bounds what it accepts before any message model is built: the payload's size, each
string, byte string, list and map (in the msgpack parser itself), the nesting depth and the range
of integers (one pass over the parsed structure, without recursion), and no extension types (max_ext_len 0).
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from typing import TypeVar

import msgpack
import pydantic

from fleet.protocol.errors import ProtocolError
from fleet.protocol.messages import Message
from fleet.protocol.refusals import Refusal

M = TypeVar("M", bound=Message)

# Big enough for a 1024x1024 RGB-D episode in PNG; anything larger is refused before parsing.
MAX_PAYLOAD_BYTES = 8 * 1024 * 1024
# No message nests deeper than a model manifest's metrics in its dataset record.
MAX_DEPTH = 16
MAX_CONTAINER_ITEMS = 4096
MAX_STR_BYTES = 1024 * 1024
# Integers beyond what a float holds exactly are no count, size or time of this protocol.
MAX_INT = 2**53

log = logging.getLogger("fleet.protocol")


def encode(message: Message) -> bytes:
    """The msgpack bytes of a message (field `schema` included).

    A field whose value is None is left out (every such field defaults to None): a receiver of
    an older version, which refuses fields it does not know, still reads every message that does
    not use a field added since (a model manifest outside a canary, say)."""
    return msgpack.packb(
        message.model_dump(mode="python", by_alias=True, exclude_none=True), use_bin_type=True
    )


def decode(kind: type[M], payload: bytes, *, max_bytes: int = MAX_PAYLOAD_BYTES) -> M:
    """Parse and validate `payload` as a `kind` message, or raise ProtocolError saying why."""
    if len(payload) > max_bytes:
        raise ProtocolError(Refusal.OVERSIZED, f"{len(payload)} bytes > limit {max_bytes}")
    try:
        data = msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=True,
            use_list=True,
            max_str_len=MAX_STR_BYTES,
            max_bin_len=max_bytes,
            max_array_len=MAX_CONTAINER_ITEMS,
            max_map_len=MAX_CONTAINER_ITEMS,
            max_ext_len=0,
        )
    except Exception as exc:  # msgpack raises several unrelated types for corrupt or oversized input
        raise ProtocolError(Refusal.NOT_MSGPACK, str(exc)[:200]) from None
    if not isinstance(data, dict):
        raise ProtocolError(Refusal.NOT_A_MAP, f"top level is {type(data).__name__}")
    _check_structure(data)
    if data.get("schema") != kind.SCHEMA:
        raise ProtocolError(Refusal.BAD_SCHEMA, f"expected {kind.SCHEMA!r}, got {data.get('schema')!r}")
    _lists_to_tuples(data)
    try:
        return kind.model_validate(data)
    except pydantic.ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "message"
        raise ProtocolError(_reason_of(first), f"{where}: {first['msg']}") from None


def _check_structure(data: dict) -> None:
    """Refuse nesting deeper than MAX_DEPTH and integers beyond MAX_INT, walking without recursion."""
    stack: list[tuple[object, int]] = [(data, 1)]
    while stack:
        value, depth = stack.pop()
        if isinstance(value, bool):
            continue
        if isinstance(value, int):
            if not -MAX_INT <= value <= MAX_INT:
                raise ProtocolError(Refusal.OUT_OF_RANGE, f"integer {value} beyond +/-2**53")
        elif isinstance(value, (dict, list)):
            if depth > MAX_DEPTH:
                raise ProtocolError(Refusal.TOO_DEEP, f"nested deeper than {MAX_DEPTH}")
            stack.extend((v, depth + 1) for v in (value.values() if isinstance(value, dict) else value))


def _lists_to_tuples(data: dict) -> None:
    """msgpack gives lists; tuple-typed fields (poses, xyz) are strict about it."""
    for key, value in data.items():
        if isinstance(value, list) and all(isinstance(x, (int, float)) for x in value):
            data[key] = tuple(value)
        elif isinstance(value, dict):
            _lists_to_tuples(value)


def _reason_of(error: dict) -> Refusal:
    kind = error["type"]
    if kind == "missing":
        return Refusal.MISSING_FIELD
    if kind == "extra_forbidden":
        return Refusal.UNKNOWN_FIELD
    if kind == "finite_number":
        return Refusal.NOT_FINITE
    if kind in {"greater_than", "greater_than_equal", "less_than", "less_than_equal"}:
        return Refusal.OUT_OF_RANGE
    if kind == "value_error":
        # Validators raise ProtocolError with their reason; pydantic keeps the exception itself.
        cause = error.get("ctx", {}).get("error")
        return cause.reason if isinstance(cause, ProtocolError) else Refusal.INVALID_VALUE
    if kind.endswith("_type") or kind.endswith("_parsing") or kind == "literal_error":
        return Refusal.WRONG_TYPE
    return Refusal.INVALID_VALUE


class RejectCounter:
    """Thread-safe counts of refused messages by reason."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: collections.Counter[str] = collections.Counter()

    def add(self, reason: Refusal) -> None:
        with self._lock:
            self._counts[str(reason)] += 1

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._counts.values())


class Decoder:
    """Decodes for one receiver, counting every refusal and logging a few of each reason.

    Logging is bounded (LOGGED_PER_MINUTE per reason): a flood of bad messages must cost a count
    each, not a line each, or the log itself becomes the bottleneck that stalls the receiver.
    """

    LOGGED_PER_MINUTE = 5

    def __init__(self, counter: RejectCounter | None = None, max_bytes: int = MAX_PAYLOAD_BYTES) -> None:
        self.rejected = counter or RejectCounter()
        self.max_bytes = max_bytes
        self._log_lock = threading.Lock()
        self._logged: dict[str, tuple[float, int]] = {}  # reason -> (minute it counts in, lines logged)

    def _log(self, schema: str, exc: ProtocolError) -> None:
        now = time.monotonic()
        with self._log_lock:
            since, n = self._logged.get(exc.reason, (now, 0))
            if now - since >= 60.0:
                since, n = now, 0
            self._logged[exc.reason] = (since, n + 1)
        if n < self.LOGGED_PER_MINUTE:
            log.warning("refused %s: %s", schema, exc)
        elif n == self.LOGGED_PER_MINUTE:
            log.warning(
                "refused %s: %s; more refusals for %s are counted but not logged for a minute",
                schema,
                exc,
                exc.reason,
            )

    def decode(self, kind: type[M], payload: bytes, *, key_robot_id: str | None = None) -> M:
        """Decode, and also check the payload's robot id against the key's (when it has one)."""
        try:
            message = decode(kind, payload, max_bytes=self.max_bytes)
            robot_id = getattr(message, "robot_id", None)
            if key_robot_id is not None and robot_id is not None and robot_id != key_robot_id:
                raise ProtocolError(
                    Refusal.ROBOT_MISMATCH, f"payload robot {robot_id!r} on key of {key_robot_id!r}"
                )
            return message
        except ProtocolError as exc:
            self.rejected.add(exc.reason)
            self._log(kind.SCHEMA, exc)
            raise
