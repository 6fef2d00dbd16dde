"""Errors of the wire protocol.

ProtocolError            a message that must be refused; `.reason` is a short, stable code
                         (counted per code) and `.detail` the human explanation (logged)
"""


class ProtocolError(ValueError):
    """A message that does not follow the protocol. Receivers refuse it and carry on."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail
