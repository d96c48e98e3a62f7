"""Image messages from their serialized bytes to numpy arrays.

`sensor_msgs/Image` and `sensor_msgs/CompressedImage` are parsed here directly from ROS1 or
CDR bytes rather than through a generic deserializer: it is faster (the pixel buffer is a
view, not a copy), and it tolerates the float32 ``depth_units`` that librealsense >= 2.49
appends after ``data`` while keeping the standard definition (a strict deserializer fails
on those with a size mismatch). That trailing value, when present, is returned per frame.

Depth encodings: ``16UC1``/``mono16`` (sensor units), ``32FC1`` (metres, NaN invalid),
and the ``compressedDepth`` transport: a 12-byte header (int32 format, float32 A, B), then
PNG or RVL (``uint32 cols, rows`` then the RVL words); 32FC1 travels as quantised inverse
depth ``q = A / z + B``, decoded as ``z = A / (q - B)`` with ``q = 0`` invalid.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Literal

import numpy as np

from depthkit.ingest.ros.imagecheck import ImageCheckError, check_image_size, check_jpeg, check_png

__all__ = [
    "DEPTH_ENCODINGS",
    "CompressedMsg",
    "DecodeError",
    "ImageMsg",
    "color_rgb",
    "decode_compressed_color",
    "decode_compressed_depth",
    "decode_rvl",
    "depth_raw",
    "parse_compressed",
    "parse_image",
    "parse_stamp",
]

Serialization = Literal["ros1", "cdr"]
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
_COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC3", "8UC1")
_U32 = struct.Struct("<I")
_F32 = struct.Struct("<f")


class DecodeError(ValueError):
    """A message's bytes do not hold a decodable image (the caller names the file and topic)."""


@dataclass(frozen=True)
class ImageMsg:
    stamp_ns: int
    height: int
    width: int
    encoding: str
    is_bigendian: bool
    step: int
    data: memoryview
    depth_units: float | None  # librealsense >= 2.49 trailing field


@dataclass(frozen=True)
class CompressedMsg:
    stamp_ns: int
    format: str
    data: memoryview


class _Cursor:
    """Reads ROS1 (no alignment) or CDR (aligned, relative to the byte after the 4-byte header)."""

    def __init__(self, raw: bytes | memoryview, serialization: Serialization) -> None:
        self.buf = memoryview(raw).cast("B")
        self.cdr = serialization == "cdr"
        if self.cdr:
            if len(self.buf) < 4:
                raise DecodeError("message shorter than its CDR header")
            if self.buf[1] not in (0, 1):
                raise DecodeError(f"unsupported CDR representation {self.buf[1]}")
            self.little = self.buf[1] == 1
            self.base = 4
        else:
            self.little = True
            self.base = 0
        self.pos = self.base

    def _align(self, n: int) -> None:
        if self.cdr:
            self.pos += -(self.pos - self.base) % n

    def u32(self) -> int:
        self._align(4)
        end = self.pos + 4
        if end > len(self.buf):
            raise DecodeError("message ends inside a field")
        value = int.from_bytes(self.buf[self.pos : end], "little" if self.little else "big")
        self.pos = end
        return value

    def u8(self) -> int:
        if self.pos >= len(self.buf):
            raise DecodeError("message ends inside a field")
        value = self.buf[self.pos]
        self.pos += 1
        return int(value)

    def bytes_(self) -> memoryview:
        n = self.u32()
        end = self.pos + n
        if end > len(self.buf):
            raise DecodeError(f"field of {n} bytes runs past the end of the message")
        out = self.buf[self.pos : end]
        self.pos = end
        return out

    def string(self) -> str:
        raw = bytes(self.bytes_())
        if self.cdr:
            raw = raw.rstrip(b"\x00")
        return raw.decode("utf-8", errors="replace")

    def stamp_ns(self) -> int:
        if not self.cdr:
            self.u32()  # seq
        sec, nsec = self.u32(), self.u32()
        self.string()  # frame_id
        return sec * 1_000_000_000 + nsec

    def remaining(self) -> memoryview:
        return self.buf[self.pos :]


def parse_stamp(raw: bytes | memoryview, serialization: Serialization) -> int:
    """The header stamp (ns) of any message that starts with a std_msgs/Header."""
    try:
        return _Cursor(raw, serialization).stamp_ns()
    except (IndexError, ValueError) as exc:
        raise DecodeError(str(exc)) from None


def parse_image(raw: bytes | memoryview, serialization: Serialization) -> ImageMsg:
    c = _Cursor(raw, serialization)
    stamp = c.stamp_ns()
    height, width = c.u32(), c.u32()
    encoding = c.string()
    bigendian = bool(c.u8())
    step = c.u32()
    data = c.bytes_()
    units: float | None = None
    tail = c.remaining()
    if not c.cdr and len(tail) == 4:
        units = float(f"{_F32.unpack(tail)[0]:.7g}")
    elif c.cdr and len(tail) >= 4:
        c._align(4)
        tail = c.remaining()
        if len(tail) == 4:
            units = float(f"{struct.unpack('<f' if c.little else '>f', tail)[0]:.7g}")
    return ImageMsg(stamp, height, width, encoding, bigendian, step, data, units)


def parse_compressed(raw: bytes | memoryview, serialization: Serialization) -> CompressedMsg:
    c = _Cursor(raw, serialization)
    stamp = c.stamp_ns()
    fmt = c.string()
    return CompressedMsg(stamp, fmt, c.bytes_())


def _pixels(img: ImageMsg, dtype: np.dtype[np.generic], channels: int) -> np.ndarray:
    item = dtype.itemsize * channels
    if img.height == 0 or img.width == 0:
        raise DecodeError("image has zero size")
    step = img.step or img.width * item
    if step < img.width * item or len(img.data) < step * (img.height - 1) + img.width * item:
        need = img.width * item * img.height
        raise DecodeError(f"{img.width}x{img.height} {img.encoding} needs {need} bytes, message has {len(img.data)}")
    dt = dtype.newbyteorder(">" if img.is_bigendian else "<")
    rows = np.ndarray(
        (img.height, img.width, channels), dtype=dt, buffer=img.data, strides=(step, item, dtype.itemsize)
    )
    out = rows if channels > 1 else rows[:, :, 0]
    return out if dt.isnative and dt == dtype else out.astype(dtype)


def depth_raw(img: ImageMsg) -> np.ndarray:
    """(H, W) uint16 sensor units for 16UC1/mono16, float32 metres for 32FC1 (a view where possible)."""
    enc = img.encoding
    if enc in ("16UC1", "mono16"):
        return _pixels(img, np.dtype(np.uint16), 1)
    if enc == "32FC1":
        return _pixels(img, np.dtype(np.float32), 1)
    raise DecodeError(f"unsupported depth encoding {enc!r} (expected one of {', '.join(DEPTH_ENCODINGS)})")


def color_rgb(img: ImageMsg) -> np.ndarray:
    """(H, W, 3) uint8 RGB from a raw colour image."""
    enc = img.encoding
    if enc in ("rgb8", "bgr8", "8UC3"):
        px = _pixels(img, np.dtype(np.uint8), 3)
        return px[:, :, ::-1] if enc == "bgr8" else px
    if enc in ("rgba8", "bgra8"):
        px = _pixels(img, np.dtype(np.uint8), 4)[:, :, :3]
        return px[:, :, ::-1] if enc == "bgra8" else px
    if enc in ("mono8", "8UC1"):
        return np.repeat(_pixels(img, np.dtype(np.uint8), 1)[:, :, None], 3, axis=2)
    raise DecodeError(f"unsupported colour encoding {enc!r} (expected one of {', '.join(_COLOR_ENCODINGS)})")


def decode_rvl(data: bytes | memoryview, n_pixels: int) -> np.ndarray:
    """Decode RVL words (Wilson 2017) into `n_pixels` uint16 values.

    Every variable-length value is a run of 4-bit nibbles (3 payload bits, high bit set on all
    but the last), read from the high nibble of little-endian 32-bit words. The values form
    (zeros, nonzeros, zigzag delta x nonzeros) groups; deltas accumulate across groups.
    """
    if n_pixels == 0:
        return np.zeros(0, np.uint16)
    buf = bytes(data)
    if len(buf) % 4:
        buf += b"\x00" * (-len(buf) % 4)
    words = np.frombuffer(buf, dtype="<u4")
    shifts = np.arange(28, -1, -4, dtype=np.uint32)
    nibbles = ((words[:, None] >> shifts[None, :]) & np.uint32(0xF)).ravel()
    last = (nibbles & 8) == 0
    ends = np.flatnonzero(last)
    if len(ends) == 0:
        raise DecodeError("RVL stream holds no values")
    starts = np.concatenate(([0], ends[:-1] + 1))
    pos = np.arange(ends[-1] + 1) - np.repeat(starts, ends - starts + 1)
    if pos.max() > 10:
        raise DecodeError("RVL value longer than 32 bits")
    payload = (nibbles[: ends[-1] + 1] & np.uint32(7)).astype(np.uint64) << (np.uint64(3) * pos.astype(np.uint64))
    vals = np.add.reduceat(payload, starts).astype(np.int64)
    out_zero = np.zeros(n_pixels, dtype=bool)
    delta_chunks: list[np.ndarray] = []
    nz_index: list[np.ndarray] = []
    i = 0
    filled = 0
    nv = len(vals)
    while filled < n_pixels:
        if i + 1 >= nv:
            raise DecodeError("RVL stream ends before the image is complete")
        zeros, nonzeros = int(vals[i]), int(vals[i + 1])
        i += 2
        if filled + zeros + nonzeros > n_pixels or i + nonzeros > nv:
            raise DecodeError("RVL stream does not match the image size")
        out_zero[filled : filled + zeros] = True
        filled += zeros
        delta_chunks.append(vals[i : i + nonzeros])
        nz_index.append(np.arange(filled, filled + nonzeros))
        filled += nonzeros
        i += nonzeros
    out = np.zeros(n_pixels, dtype=np.uint16)
    if delta_chunks:
        positive = np.concatenate(delta_chunks)
        delta = (positive >> 1) ^ -(positive & 1)
        out[np.concatenate(nz_index)] = (np.cumsum(delta) & 0xFFFF).astype(np.uint16)
    return out


def _imdecode(data: bytes | memoryview, *, depth: bool = False) -> np.ndarray:
    """PNG/JPEG bytes -> image (16-bit as it is for depth, 8-bit BGR for colour), after checking
    the declared size against the message (see `imagecheck`). OpenCV is imported here, on the
    first compressed image: raw-depth recordings never start it up."""
    import cv2

    head = bytes(data[:4])
    try:
        if head.startswith(b"\x89PNG"):
            check_png(data, bit_depth=16 if depth else None, gray=True if depth else None)
        elif head.startswith(b"\xff\xd8") and not depth:
            check_jpeg(data)
        else:
            raise ImageCheckError("image data is not a PNG" + ("" if depth else " or JPEG"))
    except ImageCheckError as exc:
        raise DecodeError(str(exc)) from None
    arr = np.frombuffer(data, dtype=np.uint8)
    try:
        img = cv2.imdecode(arr, cv2.IMREAD_UNCHANGED if depth else cv2.IMREAD_COLOR)
    except cv2.error as exc:
        raise DecodeError(f"image data is not decodable ({str(exc).strip().splitlines()[-1]})") from None
    if img is None:
        raise DecodeError("image data is not a decodable PNG/JPEG")
    return img


def decode_compressed_depth(msg: CompressedMsg) -> tuple[np.ndarray, str]:
    """compressedDepth -> (raw depth, raw encoding): uint16 units (16UC1) or float32 metres (32FC1)."""
    fmt = msg.format
    head, _, tail = fmt.partition(";")
    raw_encoding = head.strip() or "16UC1"
    if raw_encoding not in DEPTH_ENCODINGS:
        raise DecodeError(f"unsupported compressedDepth source encoding {raw_encoding!r}")
    method = "rvl" if "rvl" in tail.lower() else "png"
    data = msg.data
    if len(data) <= 12:
        raise DecodeError("compressedDepth data shorter than its 12-byte header")
    _, quant_a, quant_b = struct.unpack("<iff", data[:12])
    body = data[12:]
    if method == "png":
        q = _imdecode(body, depth=True)
        if q.ndim != 2 or q.dtype != np.uint16:
            raise DecodeError(f"compressedDepth PNG is {q.dtype} with shape {q.shape}, expected 16-bit single channel")
    else:
        if len(body) < 8:
            raise DecodeError("compressedDepth RVL data lacks its size")
        cols, rows = _U32.unpack(body[:4])[0], _U32.unpack(body[4:8])[0]
        try:  # RVL has no ratio to check: an all-zero frame of any size is 4 bytes
            check_image_size(cols, rows, "compressedDepth RVL")
        except ImageCheckError as exc:
            raise DecodeError(str(exc)) from None
        q = decode_rvl(body[8:], rows * cols).reshape(rows, cols)
    if raw_encoding == "32FC1":
        qf = q.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(q > 0, np.float32(quant_a) / (qf - np.float32(quant_b)), np.nan).astype(np.float32)
        return depth, raw_encoding
    return q, raw_encoding


def decode_compressed_color(msg: CompressedMsg) -> np.ndarray:
    """JPEG/PNG colour (``compressed`` transport) -> (H, W, 3) uint8 RGB."""
    img = _imdecode(msg.data)
    return img[:, :, ::-1]
