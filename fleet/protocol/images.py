"""What an image field may hold, judged from the PNG header before anything is decoded.

A PNG states its size and pixel format in its first 33 bytes (the signature and the IHDR chunk).
Reading them first refuses a small file that declares a huge image (decoding 8192x8192 would cost
seconds and hundreds of megabytes) and anything that is not a PNG (cv2 would decode PPM, BMP and
more), at the cost of a few byte comparisons.
"""

from __future__ import annotations

import struct

from fleet.protocol.errors import ProtocolError
from fleet.protocol.refusals import Refusal

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# IHDR colour types: 0 greyscale, 2 RGB.
_FORMATS = {"image": (2, 8, "8-bit RGB"), "depth": (0, 16, "16-bit greyscale")}


def check_png_header(data: bytes, width: int, height: int, what: str) -> None:
    """Raise ProtocolError(BAD_IMAGE) unless `data` is a PNG of `width` x `height` in the format of `what`
    ("image": 8-bit RGB; "depth": 16-bit greyscale)."""
    if len(data) < 33 or data[:8] != PNG_SIGNATURE or data[12:16] != b"IHDR":
        raise ProtocolError(Refusal.BAD_IMAGE, f"{what} is not a PNG")
    w, h, bit_depth, colour_type = struct.unpack(">IIBB", data[16:26])
    if (w, h) != (width, height):
        raise ProtocolError(Refusal.BAD_IMAGE, f"{what} declares {w}x{h}, the episode says {width}x{height}")
    want_type, want_depth, name = _FORMATS[what]
    if (colour_type, bit_depth) != (want_type, want_depth):
        raise ProtocolError(
            Refusal.BAD_IMAGE, f"{what} must be {name} PNG (colour type {colour_type}, bit depth {bit_depth})"
        )
