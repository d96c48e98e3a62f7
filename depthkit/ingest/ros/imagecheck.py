"""Checking compressed images' declared sizes before a C decoder allocates for them.

OpenCV allocates the whole image a PNG's IHDR (or a JPEG's SOF) declares before it reads a
byte of pixel data, so a crafted 167-byte message can ask for gigabytes. A declared size is
accepted only when it is plausible for the message: each side within `MAX_SIDE`, and the
raw image no larger than deflate could possibly expand the message's compressed bytes to
(1032:1 is deflate's ceiling). Chunks and segments must lie inside the message.
"""

from __future__ import annotations

import struct

__all__ = ["MAX_PIXELS", "MAX_SIDE", "ImageCheckError", "check_image_size", "check_jpeg", "check_png"]

MAX_SIDE = 16384
MAX_PIXELS = 1 << 26  # 64 Mpixel: 128 MB at 16 bit, far beyond any depth camera
_DEFLATE_RATIO = 1032
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_BE_U32 = struct.Struct(">I")
_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # PNG colour type -> samples per pixel


class ImageCheckError(ValueError):
    """A compressed image's header is impossible for its message (the caller names the file)."""


def check_image_size(width: int, height: int, what: str) -> None:
    """Reject sizes no camera produces before anything is allocated for them."""
    if width <= 0 or height <= 0:
        raise ImageCheckError(f"{what} declares an empty {width}x{height} image")
    if width > MAX_SIDE or height > MAX_SIDE or width * height > MAX_PIXELS:
        raise ImageCheckError(f"{what} declares {width}x{height} pixels (limit {MAX_SIDE} a side, {MAX_PIXELS} in all)")


def check_png(data: bytes | memoryview, *, bit_depth: int | None = None, gray: bool | None = None) -> tuple[int, int]:
    """Walk a PNG's chunks and check its IHDR against the message; returns (height, width).

    `bit_depth` and `gray` (single channel) are required values where given.
    """
    buf = memoryview(data).cast("B")
    n = len(buf)
    if n < 8 + 25 or bytes(buf[:8]) != _PNG_SIGNATURE:
        raise ImageCheckError("data is not a PNG (no PNG signature and header)")
    length = _BE_U32.unpack(buf[8:12])[0]
    if bytes(buf[12:16]) != b"IHDR" or length != 13:
        raise ImageCheckError("PNG does not start with a 13-byte IHDR chunk")
    width, height = _BE_U32.unpack(buf[16:20])[0], _BE_U32.unpack(buf[20:24])[0]
    depth, colour, interlace = buf[24], buf[25], buf[28]
    check_image_size(width, height, "PNG")
    if colour not in _CHANNELS or depth not in (1, 2, 4, 8, 16) or interlace > 1:
        raise ImageCheckError(f"PNG IHDR has an invalid bit depth {depth} / colour type {colour}")
    if bit_depth is not None and depth != bit_depth:
        raise ImageCheckError(f"PNG has bit depth {depth}, expected {bit_depth}")
    if gray is not None and (_CHANNELS[colour] == 1 and colour == 0) != gray:
        raise ImageCheckError(f"PNG has colour type {colour}, expected {'grayscale' if gray else 'colour'}")
    pos, idat, ended = 33, 0, False
    while pos + 12 <= n:
        length = _BE_U32.unpack(buf[pos : pos + 4])[0]
        kind = bytes(buf[pos + 4 : pos + 8])
        if pos + 12 + length > n:
            name = kind.decode("latin-1")
            raise ImageCheckError(f"PNG chunk {name!r} of {length} bytes runs past the end of the message ({n} bytes)")
        if kind == b"IDAT":
            idat += length
        pos += 12 + length
        if kind == b"IEND":
            ended = True
            break
    if not ended:
        raise ImageCheckError(f"PNG ends before its IEND chunk ({n} bytes; truncated)")
    row_bytes = (width * _CHANNELS[colour] * depth + 7) // 8 + 1
    raw = row_bytes * height
    if raw > _DEFLATE_RATIO * idat + 1024:
        raise ImageCheckError(
            f"PNG declares {width}x{height} pixels ({raw} bytes), more than its {idat} compressed bytes can hold"
        )
    return height, width


def check_jpeg(data: bytes | memoryview) -> tuple[int, int]:
    """Find a JPEG's frame header (SOFn) inside the message and check its size; returns (height, width)."""
    buf = memoryview(data).cast("B")
    n = len(buf)
    if n < 4 or buf[0] != 0xFF or buf[1] != 0xD8:
        raise ImageCheckError("data is not a JPEG (no SOI marker)")
    pos = 2
    while pos + 4 <= n:
        if buf[pos] != 0xFF:
            raise ImageCheckError(f"JPEG segment at byte {pos} does not start with a marker")
        marker = buf[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):
            pos += 2
            continue
        length = (buf[pos + 2] << 8) | buf[pos + 3]
        if length < 2 or pos + 2 + length > n:
            raise ImageCheckError(f"JPEG segment of {length} bytes runs past the end of the message ({n} bytes)")
        if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF):
            if length < 8:
                raise ImageCheckError("JPEG frame header is too short")
            height = (buf[pos + 5] << 8) | buf[pos + 6]
            width = (buf[pos + 7] << 8) | buf[pos + 8]
            check_image_size(width, height, "JPEG")
            # entropy coding spends at least two bits per 8x8 block; 64 blocks a byte is generous
            if width * height > 64 * 64 * max(n - pos, 1):
                raise ImageCheckError(f"JPEG declares {width}x{height} pixels, more than its {n} bytes can hold")
            return height, width
        if marker == 0xDA:
            break
        pos += 2 + length
    raise ImageCheckError(f"JPEG has no frame header before its image data ({n} bytes)")
