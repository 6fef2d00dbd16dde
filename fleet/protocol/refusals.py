"""Why a message was refused: one code per kind of refusal, the same on both ends of the wire.

A refused episode's ack carries its reason as text, `CODE: detail` (docs/wire.md lists the codes),
so that a person reading a log sees why. Programs do not read the text: the coordinator refuses
with a `Refusal` (a ProtocolError's `reason`, an Outcome of the store), and the agent reads the
ack's `refusal`, which `refusal_of` parses from the text here, the one place that does.
"""

from __future__ import annotations

import enum


class Refusal(enum.StrEnum):
    OVERSIZED = "oversized"
    NOT_MSGPACK = "not_msgpack"
    NOT_A_MAP = "not_a_map"
    BAD_SCHEMA = "bad_schema"
    TOO_DEEP = "too_deep"
    MISSING_FIELD = "missing_field"
    UNKNOWN_FIELD = "unknown_field"
    WRONG_TYPE = "wrong_type"
    NOT_FINITE = "not_finite"
    OUT_OF_RANGE = "out_of_range"
    BAD_ID = "bad_id"
    BAD_IMAGE = "bad_image"
    INVALID_VALUE = "invalid_value"
    BAD_KEY = "bad_key"
    EMPTY = "empty"
    ROBOT_MISMATCH = "robot_mismatch"
    NO_CONSENT = "no_consent"  # the agent keeps the refusal's record but drops the image
    WRONG_HOME = "wrong_home"
    STORE_REFUSED = "store_refused"
    INTERNAL_ERROR = "internal_error"

    def explain(self, detail: str = "") -> str:
        """The reason as the wire carries it: the code, then what a person needs to know."""
        return f"{self.value}: {detail}" if detail else self.value


def refusal_of(reason: str) -> Refusal | None:
    """The code of a reason `Refusal.explain` wrote; None for one this version does not know
    (a newer coordinator's)."""
    try:
        return Refusal(reason.split(":", 1)[0].strip())
    except ValueError:
        return None
