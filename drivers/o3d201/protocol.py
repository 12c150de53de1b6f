"""Pure O3D201 protocol code: image blocks, the image-channel stream, request letters, XML-RPC replies.

No I/O here, so every function can be fuzzed and the fake reuses it. See
``PROTOCOL.md`` next to this file for the wire format as this driver implements it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from drivers.errors import DeviceRefused, ProtocolError
from drivers.frames import TOF_COLS as COLS  # the ToF image's shape lives in drivers.frames
from drivers.frames import TOF_HEADER_FLOATS as HEADER_FLOATS
from drivers.frames import TOF_ROWS as ROWS
from drivers.frames import TOF_VALID_ROWS as VALID_ROWS  # rows 0..47 optical, 48..49 kept raw

HEADER_BYTES = HEADER_FLOATS * 4  # 376
PIXEL_BYTES = ROWS * COLS * 4  # 12800
BLOCK_BYTES = HEADER_BYTES + PIXEL_BYTES  # 13176
# The data-size field is documented only as "data size": accept the pixel bytes or the whole block.
DATA_SIZES = (PIXEL_BYTES, BLOCK_BYTES)
_BE = np.dtype(">f4")

# Image types (header index 2) and the request letter that asks for each.
DISTANCE, AMPLITUDE = 1, 3
NORMAL_X, NORMAL_Y, NORMAL_Z = 5, 6, 7
CART_X, CART_Y, CART_Z = 8, 9, 10
IMAGE_TYPES = {DISTANCE: "distance", AMPLITUDE: "amplitude", NORMAL_X: "normal_x", NORMAL_Y: "normal_y",
               NORMAL_Z: "normal_z", CART_X: "x", CART_Y: "y", CART_Z: "z"}
LETTERS = {DISTANCE: "d", AMPLITUDE: "i", CART_X: "x", CART_Y: "y", CART_Z: "z",
           NORMAL_X: "e", NORMAL_Y: "f", NORMAL_Z: "g"}
TYPE_OF_LETTER = {v: k for k, v in LETTERS.items()}
QUIT = b"q"

# MDAXMLSetTrigger modes.
TRIGGER_MODES = {"hw_rising": 1, "hw_falling": 2, "free": 3, "software": 4}
TRIGGER_MODE_NAMES = {v: k for k, v in TRIGGER_MODES.items()}
# Modulation-frequency index -> MHz (3 = double-frequency mode, two frequencies combined).
MODULATION_FREQUENCIES_MHZ = {0: 23.0, 1: 20.4, 2: 20.6, 3: None}
SPEED_OF_LIGHT = 299_792_458.0


def unambiguous_range_m(modulation_frequency: int) -> float:
    """c / 2f; for double-frequency mode the beat of 23 and 20.4 MHz (an assumption of this driver)."""
    mhz = MODULATION_FREQUENCIES_MHZ[modulation_frequency]
    if mhz is None:
        mhz = 23.0 - 20.4
    return SPEED_OF_LIGHT / (2 * mhz * 1e6)


# ---------------------------------------------------------------- header

# Named header fields (index into the 94 floats). Indices not named are internal to ifm.
HEADER_INDEX = {
    "data_size": 0, "header_size": 1, "image_type": 2, "version": 3, "sampling_mode": 4,
    "illumination_mode": 5, "frequency_mode": 6, "unambiguous_range": 7, "evaluation_time": 8,
    "integration_time_1": 9, "integration_time_2": 10, "timestamp_s": 11, "timestamp_us": 12,
    "median_filter": 13, "mean_filter": 14, "error_code": 19, "trigger_mode": 23, "ifm_time": 28,
}


@dataclass
class Header:
    """The 94-float header of one image block, named fields plus every raw value."""

    data_size: float = float(BLOCK_BYTES)
    header_size: float = float(HEADER_BYTES)
    image_type: float = float(DISTANCE)
    version: float = 0.0
    sampling_mode: float = 0.0
    illumination_mode: float = 0.0
    frequency_mode: float = 0.0
    unambiguous_range: float = 0.0  # m
    evaluation_time: float = 0.0  # ms
    integration_time_1: float = 0.0  # us
    integration_time_2: float = 0.0  # us
    timestamp_s: float = 0.0
    timestamp_us: float = 0.0
    median_filter: float = 0.0
    mean_filter: float = 0.0
    error_code: float = 0.0
    trigger_mode: float = 0.0
    ifm_time: float = 0.0
    # All 94 values as float32, so internal fields survive a round trip.
    raw: np.ndarray = field(default_factory=lambda: np.zeros(HEADER_FLOATS, np.float32), repr=False)

    @classmethod
    def from_array(cls, arr: Sequence[float] | np.ndarray) -> Header:
        a = np.asarray(arr, dtype=np.float32).reshape(-1)
        if a.size != HEADER_FLOATS:
            raise ProtocolError(f"header has {a.size} values, expected {HEADER_FLOATS}", offset=min(a.size, HEADER_FLOATS) * 4)
        kw = {name: float(a[i]) for name, i in HEADER_INDEX.items()}
        return cls(**kw, raw=a.copy())

    @classmethod
    def from_bytes(cls, data: bytes, base_offset: int = 0) -> Header:
        if len(data) < HEADER_BYTES:
            raise ProtocolError(f"truncated header: {len(data)} of {HEADER_BYTES} bytes", offset=base_offset + len(data))
        return cls.from_array(np.frombuffer(data[:HEADER_BYTES], dtype=_BE).astype(np.float32))

    def to_array(self) -> np.ndarray:
        a = np.array(self.raw, dtype=np.float32).reshape(-1)
        if a.size != HEADER_FLOATS:
            a = np.zeros(HEADER_FLOATS, np.float32)
        for f in fields(self):
            if f.name in HEADER_INDEX:
                a[HEADER_INDEX[f.name]] = getattr(self, f.name)
        return a

    def to_bytes(self) -> bytes:
        return self.to_array().astype(_BE).tobytes()

    @property
    def timestamp_total_us(self) -> int:
        return int(self.timestamp_s) * 1_000_000 + int(self.timestamp_us)

    @property
    def image_type_name(self) -> str:
        return IMAGE_TYPES.get(int(self.image_type), f"unknown({self.image_type})")


# ---------------------------------------------------------------- image blocks

@dataclass
class Image:
    header: Header
    data: np.ndarray  # (50, 64) float32, native byte order
    offset: int = 0  # byte offset of the block within the stream it came from

    @property
    def image_type(self) -> int:
        return int(self.header.image_type)


def _first_nonfinite(values: np.ndarray) -> int | None:
    bad = ~np.isfinite(values)
    if not bad.any():
        return None
    return int(np.argmax(bad))


def check_header(h: np.ndarray, base_offset: int = 0) -> Header:
    """Validate the 94 header floats (native float32). Raises ProtocolError naming the byte offset."""
    i = _first_nonfinite(h)
    if i is not None:
        raise ProtocolError(f"header value {i} is {h[i]!r} (NaN/Inf)", offset=base_offset + 4 * i)
    if h[1] != HEADER_BYTES:
        raise ProtocolError(f"header size field is {h[1]:g}, expected {HEADER_BYTES}", offset=base_offset + 4)
    if h[0] not in DATA_SIZES:
        raise ProtocolError(f"data size field is {h[0]:g}, expected {PIXEL_BYTES} or {BLOCK_BYTES} "
                            f"for a {COLS}x{ROWS} image", offset=base_offset)
    if h[2] not in IMAGE_TYPES:
        raise ProtocolError(f"unknown image type {h[2]:g}", offset=base_offset + 8)
    return Header.from_array(h)


def check_pixels(px: np.ndarray, base_offset: int) -> None:
    """NaN policy: the camera marks invalid pixels with negative values, never NaN, so NaN/Inf is corruption."""
    i = _first_nonfinite(px)
    if i is not None:
        r, c = divmod(i, COLS)
        raise ProtocolError(f"pixel (row {r}, col {c}) is {px[i]!r} (NaN/Inf)", offset=base_offset + 4 * i)


def encode_image(header: Header, data: np.ndarray) -> bytes:
    """One block: header then 64x50 float32, big-endian, row-major."""
    d = np.asarray(data, dtype=np.float32)
    if d.shape != (ROWS, COLS):
        raise ValueError(f"image must be ({ROWS}, {COLS}), got {d.shape}")
    return header.to_bytes() + d.astype(_BE).tobytes()


def decode_image(data: bytes, base_offset: int = 0) -> Image:
    """Decode exactly one block from ``data`` (extra bytes are an error)."""
    p = ImageStreamParser(base_offset=base_offset)
    images = p.feed(data)
    p.close()
    if len(images) != 1:
        raise ProtocolError(f"expected one image block, got {len(images)}", offset=base_offset + len(data))
    return images[0]


class ImageStreamParser:
    """Incremental parser for the image channel: feed arbitrary chunks, get complete images.

    Offsets in errors count bytes since the parser was created (plus ``base_offset``).
    After an error the parser stays failed: the stream has lost its framing.
    """

    def __init__(self, base_offset: int = 0):
        self._buf = bytearray()
        self._offset = base_offset  # stream offset of _buf[0]
        self._header: Header | None = None
        self._failed: ProtocolError | None = None

    @property
    def in_block(self) -> bool:
        return bool(self._buf) or self._header is not None

    @property
    def stream_offset(self) -> int:
        return self._offset + len(self._buf)

    def feed(self, data: bytes) -> list[Image]:
        if self._failed is not None:
            raise self._failed
        self._buf += data
        out: list[Image] = []
        try:
            while True:
                if self._header is None:
                    if len(self._buf) < HEADER_BYTES:
                        break
                    h = np.frombuffer(bytes(self._buf[:HEADER_BYTES]), dtype=_BE).astype(np.float32)
                    self._header = check_header(h, self._offset)
                if len(self._buf) < BLOCK_BYTES:
                    break
                px = np.frombuffer(bytes(self._buf[HEADER_BYTES:BLOCK_BYTES]), dtype=_BE).astype(np.float32)
                check_pixels(px, self._offset + HEADER_BYTES)
                out.append(Image(self._header, px.reshape(ROWS, COLS), self._offset))
                del self._buf[:BLOCK_BYTES]
                self._offset += BLOCK_BYTES
                self._header = None
        except ProtocolError as exc:
            self._failed = exc
            raise
        return out

    def close(self) -> None:
        """End of stream: raise if it ended inside a block."""
        if self._failed is not None:
            raise self._failed
        n = len(self._buf)
        if self._header is None and n:
            self._failed = ProtocolError(f"truncated header: stream ended after {n} of {HEADER_BYTES} bytes",
                                         offset=self._offset + n)
        elif self._header is not None:
            self._failed = ProtocolError(f"truncated image data: stream ended after {n - HEADER_BYTES} of "
                                         f"{PIXEL_BYTES} pixel bytes", offset=self._offset + n)
        if self._failed is not None:
            raise self._failed


# ---------------------------------------------------------------- request letters

@dataclass(frozen=True)
class Request:
    types: tuple[int, ...]  # image types, in the order the camera answers them
    sync: bool  # True: answered with the next triggered frame; False: the latest frame


def encode_request(types: Iterable[int], sync: bool) -> bytes:
    """``[1, 3], sync=True`` -> ``b"Di"`` (upper-case first letter = synchronous)."""
    letters = [LETTERS[t] for t in types]
    if not letters:
        raise ValueError("a request needs at least one image type")
    if sync:
        letters[0] = letters[0].upper()
    return "".join(letters).encode("ascii")


def split_requests(data: bytes, base_offset: int = 0) -> tuple[list[Request], bool]:
    """Group request letters into requests; returns ``(requests, quit_seen)``.

    An upper-case letter starts a synchronous request; a lower-case letter joins
    the current request unless its type is already in it. Bytes after ``q`` are ignored.
    """
    out: list[Request] = []
    cur: list[int] = []
    sync = False
    for i, b in enumerate(data):
        ch = chr(b)
        if ch == "q":
            if cur:
                out.append(Request(tuple(cur), sync))
            return out, True
        t = TYPE_OF_LETTER.get(ch.lower())
        if t is None or not ch.isalpha():
            raise ProtocolError(f"unknown request letter {ch!r}", offset=base_offset + i)
        if ch.isupper() or t in cur:
            if cur:
                out.append(Request(tuple(cur), sync))
            cur, sync = [t], ch.isupper()
        else:
            cur.append(t)
    if cur:
        out.append(Request(tuple(cur), sync))
    return out, False


# ---------------------------------------------------------------- XML-RPC replies

# Error statuses the fake answers (the real camera's non-zero codes are not public;
# the driver treats any non-zero status as DeviceRefused and keeps the code).
ERR_NOT_CONNECTED = 1
ERR_WRONG_STATE = 2
ERR_INVALID_ARGUMENT = 3
ERR_REFUSED = 4


def check_reply(method: str, reply: object) -> list:
    """Every method returns an array whose first element is the status (0 = OK)."""
    if not isinstance(reply, (list, tuple)) or not reply:
        raise ProtocolError(f"{method}: reply is not a non-empty array: {reply!r:.80}")
    status = reply[0]
    if isinstance(status, bool) or not isinstance(status, (int, float)) or not math.isfinite(status) \
            or int(status) != status:
        raise ProtocolError(f"{method}: status {status!r:.40} is not an integer")
    if status != 0:
        raise DeviceRefused(f"{method} refused with status {int(status)}", code=int(status))
    return list(reply)


def _int_at(method: str, reply: list, i: int) -> int:
    if len(reply) <= i:
        raise ProtocolError(f"{method}: reply has {len(reply)} elements, need index {i}")
    v = reply[i]
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, str):
        v = v.strip()
        if not v.lstrip("-").isdigit():
            raise ProtocolError(f"{method}: element {i} {v!r:.40} is not an integer")
        return int(v)
    if not isinstance(v, (int, float)) or not math.isfinite(v) or int(v) != v:
        raise ProtocolError(f"{method}: element {i} {v!r:.40} is not an integer")
    return int(v)


def parse_connect_reply(reply: object) -> tuple[str, str]:
    """``MDAXMLConnectCP`` -> ``(firmware, device_type)``, e.g. ``('4041', 'O3D201AB')``."""
    r = check_reply("MDAXMLConnectCP", reply)
    if len(r) < 3:
        raise ProtocolError(f"MDAXMLConnectCP: reply has {len(r)} elements, expected 3")
    return str(r[1]), str(r[2])


def parse_int_reply(method: str, reply: object, index: int = 1) -> int:
    return _int_at(method, check_reply(method, reply), index)


@dataclass(frozen=True)
class FrontendData:
    """Imager settings, as ``MDAXMLSetFrontendData(0, f, s, 0, t1, t2, 20, mute)`` takes them."""

    modulation_frequency: int = 0
    sampling_mode: int = 0  # 0 = single, 1 = double sampling (high dynamic)
    integration_time_us: int = 500
    integration_time2_us: int = 2000
    reset_time_us: int = 20
    inter_frame_mute_ms: int = 20

    def to_params(self) -> list[int]:
        return [0, self.modulation_frequency, self.sampling_mode, 0, self.integration_time_us,
                self.integration_time2_us, self.reset_time_us, self.inter_frame_mute_ms]

    @classmethod
    def from_params(cls, params: Sequence[object]) -> FrontendData:
        if len(params) != 8:
            raise ProtocolError(f"MDAXMLSetFrontendData takes 8 values, got {len(params)}")
        v = [_int_at("MDAXMLSetFrontendData", list(params), i) for i in range(8)]
        return cls(v[1], v[2], v[4], v[5], v[6], v[7])

    def validate(self) -> str | None:
        """Return a problem description or None."""
        if self.modulation_frequency not in MODULATION_FREQUENCIES_MHZ:
            return f"modulation frequency index {self.modulation_frequency} not in 0..3"
        if self.sampling_mode not in (0, 1):
            return f"sampling mode {self.sampling_mode} not in 0..1"
        for name in ("integration_time_us", "integration_time2_us"):
            v = getattr(self, name)
            if not 1 <= v <= 5000:
                return f"{name} {v} not in 1..5000"
        if not 0 <= self.inter_frame_mute_ms <= 1000:
            return f"inter-frame mute {self.inter_frame_mute_ms} not in 0..1000"
        return None

    def to_reply(self) -> list[int]:
        """``MDAXMLGetFrontendData`` reply: the status followed by the Set parameters."""
        return [0, *self.to_params()]

    @classmethod
    def from_reply(cls, reply: object) -> FrontendData:
        r = check_reply("MDAXMLGetFrontendData", reply)
        if len(r) < 9:
            raise ProtocolError(f"MDAXMLGetFrontendData: reply has {len(r)} elements, expected 9")
        return cls.from_params(r[1:9])
