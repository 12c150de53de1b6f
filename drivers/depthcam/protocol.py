"""Wire format of the USB RGB-D depth camera (pure: no I/O, shared by driver, fake and recorder).

The vendor format is not public; this is the framing the driver expects,
documented in ``PROTOCOL.md`` next to this file. In short:

- vendor control requests on endpoint 0: ``GET_INFO`` (in), ``START_STREAM``,
  ``STOP_STREAM``, ``SOFT_TRIGGER`` (out);
- frames on bulk-in endpoint ``0x81``: a 36-byte little-endian header
  (magic, version, format, frame id, device µs, width, height, payload size,
  payload CRC-32, header CRC-32) followed by the payload; one frame per USB
  transfer sequence, any chunking allowed on the host side.

Every parse failure is a :class:`drivers.errors.ProtocolError` carrying the
byte offset (within the stream fed to the assembler, or within the buffer).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

from drivers.errors import ProtocolError

# --- USB identity -----------------------------------------------------------------------------
DEFAULT_VID = 0x04B4
DEFAULT_PID = 0x1003
INTERFACE = 0
EP_BULK_IN = 0x81
MAX_PACKET = 512  # USB 2.0 high-speed bulk
DEFAULT_TRANSFER = 1 << 20  # bytes the host asks for per bulk read

# --- vendor control requests ------------------------------------------------------------------
REQTYPE_VENDOR_IN = 0xC0  # device-to-host | vendor | device
REQTYPE_VENDOR_OUT = 0x40  # host-to-device | vendor | device
REQ_GET_INFO = 0x01
REQ_START_STREAM = 0x10
REQ_STOP_STREAM = 0x11
REQ_SOFT_TRIGGER = 0x12

REQUEST_NAMES = {REQ_GET_INFO: "GET_INFO", REQ_START_STREAM: "START_STREAM",
                 REQ_STOP_STREAM: "STOP_STREAM", REQ_SOFT_TRIGGER: "SOFT_TRIGGER"}

# START_STREAM wValue: trigger mode
MODE_FREE = 0  # frames back to back
MODE_SOFTWARE = 1  # one frame pair per SOFT_TRIGGER
MODE_HARDWARE = 2  # one frame pair per edge on the external trigger input
MODES = {"free": MODE_FREE, "software": MODE_SOFTWARE, "hardware": MODE_HARDWARE}

# --- GET_INFO reply (32 bytes) ----------------------------------------------------------------
INFO_MAGIC = b"DCIF"
INFO_STRUCT = struct.Struct("<4sBBBBHHHHHHHI6x")
INFO_SIZE = INFO_STRUCT.size  # 32
DEPTH_FORMAT_U8_LINEAR = 1


@dataclass(frozen=True)
class Info:
    fw_major: int
    fw_minor: int
    fw_patch: int
    depth_format: int  # 1 = 8-bit grey levels, linear in mm
    rgb_width: int
    rgb_height: int
    depth_width: int
    depth_height: int
    near_mm: int  # nominal working range (informative; the mapping is calibrated on the host)
    far_mm: int
    max_transfer: int

    @property
    def firmware(self) -> str:
        return f"{self.fw_major}.{self.fw_minor}.{self.fw_patch}"

    def pack(self) -> bytes:
        return _pack_info(self)

    @classmethod
    def unpack(cls, data: bytes) -> Info:
        data = bytes(data)
        if len(data) < INFO_SIZE:
            raise ProtocolError(f"GET_INFO reply is {len(data)} bytes, expected {INFO_SIZE}", offset=len(data),
                                data=data)
        (magic, version, major, minor, fmt, patch, rw, rh, dw, dh, near, far,
         max_transfer) = INFO_STRUCT.unpack_from(data)
        if magic != INFO_MAGIC:
            raise ProtocolError(f"GET_INFO magic {magic!r}, expected {INFO_MAGIC!r}", offset=0, data=data)
        if version != 1:
            raise ProtocolError(f"GET_INFO version {version}, expected 1", offset=4, data=data)
        return cls(major, minor, patch, fmt, rw, rh, dw, dh, near, far, max_transfer)


def _pack_info(i: Info) -> bytes:
    return INFO_STRUCT.pack(INFO_MAGIC, 1, i.fw_major, i.fw_minor, i.depth_format, i.fw_patch,
                            i.rgb_width, i.rgb_height, i.depth_width, i.depth_height, i.near_mm, i.far_mm,
                            i.max_transfer)


# --- frames on bulk-in ------------------------------------------------------------------------
FRAME_MAGIC = b"DCFR"
FRAME_VERSION = 1
FMT_RGB888 = 1
FMT_DEPTH_U8 = 2
FORMAT_NAMES = {FMT_RGB888: "rgb", FMT_DEPTH_U8: "depth"}
BYTES_PER_PIXEL = {FMT_RGB888: 3, FMT_DEPTH_U8: 1}
MAX_SIDE = 4096  # sanity bound so a bad header can never make us wait for gigabytes

# magic, version, format, header_len, frame_id, t_device_us, width, height, payload_size, payload_crc
_HEAD = struct.Struct("<4sBBHIQHHII")
HEADER_CRC = struct.Struct("<I")
HEADER_SIZE = _HEAD.size + HEADER_CRC.size  # 36
OFF_PAYLOAD_CRC = 28  # byte offset of the payload CRC field within the header


@dataclass(frozen=True)
class FrameHeader:
    fmt: int
    frame_id: int
    t_device_us: int
    width: int
    height: int
    payload_size: int
    payload_crc: int

    @property
    def kind(self) -> str:
        return FORMAT_NAMES.get(self.fmt, f"format {self.fmt}")


@dataclass(frozen=True)
class Frame:
    header: FrameHeader
    payload: bytes

    @property
    def kind(self) -> str:
        return self.header.kind


def encode_frame(fmt: int, frame_id: int, t_device_us: int, width: int, height: int, payload: bytes) -> bytes:
    """One complete frame message: header + payload."""
    payload = bytes(payload)
    head = _HEAD.pack(FRAME_MAGIC, FRAME_VERSION, fmt, HEADER_SIZE, frame_id & 0xFFFFFFFF,
                      t_device_us & 0xFFFFFFFFFFFFFFFF, width, height, len(payload), zlib.crc32(payload))
    return head + HEADER_CRC.pack(zlib.crc32(head)) + payload


def split_transfers(message: bytes, max_transfer: int = DEFAULT_TRANSFER) -> list[bytes]:
    """How the device sends one message: transfers of at most ``max_transfer`` bytes (last one short)."""
    if max_transfer <= 0:
        raise ValueError("max_transfer must be positive")
    return [message[i:i + max_transfer] for i in range(0, len(message), max_transfer)] or [b""]


def parse_header(buf: bytes | bytearray | memoryview, offset: int = 0) -> FrameHeader:
    """Parse and check a header at ``buf[0:36]``; ``offset`` is where ``buf`` starts in the stream."""
    if len(buf) < HEADER_SIZE:
        raise ProtocolError(f"truncated header: {len(buf)} of {HEADER_SIZE} bytes", offset=offset + len(buf))
    raw = bytes(buf[:HEADER_SIZE])
    (magic, version, fmt, header_len, frame_id, t_us, width, height, size, crc) = _HEAD.unpack_from(raw)
    if magic != FRAME_MAGIC:
        raise ProtocolError(f"bad frame magic {magic!r}, expected {FRAME_MAGIC!r}", offset=offset)
    (hcrc,) = HEADER_CRC.unpack_from(raw, _HEAD.size)
    if zlib.crc32(raw[:_HEAD.size]) != hcrc:
        raise ProtocolError("header CRC mismatch", offset=offset + _HEAD.size)
    if version != FRAME_VERSION:
        raise ProtocolError(f"frame version {version}, expected {FRAME_VERSION}", offset=offset + 4)
    if header_len != HEADER_SIZE:
        raise ProtocolError(f"header length {header_len}, expected {HEADER_SIZE}", offset=offset + 6)
    if fmt not in BYTES_PER_PIXEL:
        raise ProtocolError(f"unknown frame format {fmt}", offset=offset + 5)
    if not (0 < width <= MAX_SIDE and 0 < height <= MAX_SIDE):
        raise ProtocolError(f"frame size {width}x{height} out of range", offset=offset + 20)
    expected = width * height * BYTES_PER_PIXEL[fmt]
    if size != expected:
        raise ProtocolError(f"payload size {size} does not match {FORMAT_NAMES[fmt]} {width}x{height} "
                            f"({expected} bytes)", offset=offset + 24)
    return FrameHeader(fmt, frame_id, t_us, width, height, size, crc)


def check_payload(header: FrameHeader, payload: bytes, offset: int = 0) -> None:
    """``offset`` is the stream offset of the payload's first byte."""
    if len(payload) != header.payload_size:
        raise ProtocolError(f"payload is {len(payload)} bytes, header says {header.payload_size}",
                            offset=offset + len(payload))
    if zlib.crc32(payload) != header.payload_crc:
        raise ProtocolError(f"payload CRC mismatch in {header.kind} frame {header.frame_id}", offset=offset)


def decode_frame(message: bytes) -> Frame:
    """Parse exactly one complete message (header + payload, nothing more)."""
    h = parse_header(message)
    payload = bytes(message[HEADER_SIZE:])
    if len(payload) > h.payload_size:
        raise ProtocolError(f"{len(payload) - h.payload_size} trailing bytes after the payload",
                            offset=HEADER_SIZE + h.payload_size)
    check_payload(h, payload, HEADER_SIZE)
    return Frame(h, payload)


class FrameAssembler:
    """Incremental frame parser over arbitrary chunks of the bulk-in byte stream.

    ``feed(chunk)`` buffers bytes; ``next_frame()`` returns the next complete
    :class:`Frame`, ``None`` when more bytes are needed, or raises
    :class:`ProtocolError` (stream offset included). After an error the
    assembler has already skipped the bad bytes and searches for the next
    magic, so the caller may simply keep going.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._base = 0  # stream offset of _buf[0]
        self._header: FrameHeader | None = None
        self._resync = False
        self.errors = 0
        self.skipped = 0  # bytes discarded while resynchronising

    @property
    def offset(self) -> int:
        """Stream offset of the first byte not yet consumed."""
        return self._base

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def reset(self) -> None:
        """Forget everything buffered (e.g. after stream restart)."""
        self._base += len(self._buf)
        self._buf.clear()
        self._header = None
        self._resync = False

    def feed(self, chunk: bytes | bytearray | memoryview) -> None:
        self._buf += chunk

    def _drop(self, n: int) -> None:
        del self._buf[:n]
        self._base += n

    def _skip_to_magic(self) -> bool:
        i = self._buf.find(FRAME_MAGIC, 1 if self._resync else 0)
        if i < 0:
            # Keep a possible partial magic at the end.
            keep = len(FRAME_MAGIC) - 1
            n = max(0, len(self._buf) - keep)
            self.skipped += n
            self._drop(n)
            return False
        self.skipped += i
        self._drop(i)
        self._resync = False
        return True

    def _fail(self, exc: ProtocolError) -> ProtocolError:
        self.errors += 1
        self._header = None
        self._resync = True  # skip at least one byte, then look for the next magic
        return exc

    def next_frame(self) -> Frame | None:
        if self._header is None:
            if self._resync and not self._skip_to_magic():
                return None
            if len(self._buf) < HEADER_SIZE:
                # A wrong magic is detectable early: fail fast instead of waiting for a whole header.
                n = min(len(self._buf), len(FRAME_MAGIC))
                if bytes(self._buf[:n]) != FRAME_MAGIC[:n]:
                    raise self._fail(ProtocolError(f"bad frame magic {bytes(self._buf[:n])!r}", offset=self._base))
                return None
            try:
                self._header = parse_header(self._buf, self._base)
            except ProtocolError as exc:
                raise self._fail(exc) from None
        h = self._header
        end = HEADER_SIZE + h.payload_size
        if len(self._buf) < end:
            return None
        payload = bytes(self._buf[HEADER_SIZE:end])
        start = self._base + HEADER_SIZE
        try:
            check_payload(h, payload, start)
        except ProtocolError as exc:
            self._drop(end)  # the header was sound, so its length is trustworthy: skip the whole frame
            self._resync = False
            self.errors += 1
            self._header = None
            raise exc from None
        self._drop(end)
        self._header = None
        return Frame(h, payload)

    def frames(self) -> list[Frame]:
        """All complete frames buffered now (stops at, and raises, the first error)."""
        out = []
        while (f := self.next_frame()) is not None:
            out.append(f)
        return out


# --- USB standard descriptors (what the fake backend answers) -----------------------------------
LANGID_EN_US = 0x0409


def string_descriptor(text: str) -> bytes:
    body = text.encode("utf-16-le")
    if len(body) + 2 > 255:
        raise ValueError("string descriptor too long")
    return bytes([len(body) + 2, 3]) + body


def langid_descriptor(langids: tuple[int, ...] = (LANGID_EN_US,)) -> bytes:
    body = b"".join(struct.pack("<H", x) for x in langids)
    return bytes([len(body) + 2, 3]) + body
