"""Depth camera wire format (pure): round trips, typed errors with offsets, fuzzing."""

import struct
import zlib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.depthcam import protocol as P
from drivers.errors import ProtocolError


def _msg(frame_id=7, fmt=P.FMT_DEPTH_U8, w=5, h=3, t_us=123456):
    bpp = P.BYTES_PER_PIXEL[fmt]
    payload = bytes((frame_id * 31 + i) & 0xFF for i in range(w * h * bpp))
    return P.encode_frame(fmt, frame_id, t_us, w, h, payload), payload


def test_frame_round_trip_fields():
    m, payload = _msg(frame_id=42, fmt=P.FMT_RGB888, w=4, h=2, t_us=987654321)
    assert len(m) == P.HEADER_SIZE + 4 * 2 * 3
    f = P.decode_frame(m)
    assert (f.header.frame_id, f.header.t_device_us, f.header.width, f.header.height) == (42, 987654321, 4, 2)
    assert f.kind == "rgb" and f.payload == payload
    assert f.header.payload_crc == zlib.crc32(payload)
    assert m[:4] == P.FRAME_MAGIC
    assert struct.unpack_from("<I", m, P.OFF_PAYLOAD_CRC)[0] == zlib.crc32(payload)


def test_info_round_trip_and_errors():
    i = P.Info(1, 4, 2, 1, 1280, 960, 237, 235, 600, 800, 1 << 18)
    raw = i.pack()
    assert len(raw) == P.INFO_SIZE == 32
    assert P.Info.unpack(raw) == i and i.firmware == "1.4.2"
    with pytest.raises(ProtocolError, match="expected 32") as e:
        P.Info.unpack(raw[:10])
    assert e.value.offset == 10
    with pytest.raises(ProtocolError, match="magic") as e:
        P.Info.unpack(b"XXXX" + raw[4:])
    assert e.value.offset == 0


@pytest.mark.parametrize("where,match,offset", [
    (0, "bad frame magic", 0),
    (10, "header CRC", 32),  # a byte inside the header: reported at the header CRC field
    (P.HEADER_SIZE + 3, "payload CRC", P.HEADER_SIZE),
])
def test_corruption_is_a_protocol_error_with_offset(where, match, offset):
    m, _ = _msg()
    bad = bytearray(m)
    bad[where] ^= 0xFF
    with pytest.raises(ProtocolError, match=match) as e:
        P.decode_frame(bytes(bad))
    assert e.value.offset == offset
    assert f"at byte {offset}" in str(e.value)


def test_wrong_size_and_truncation():
    head = bytearray(P.encode_frame(P.FMT_DEPTH_U8, 1, 0, 5, 3, bytes(15))[:P.HEADER_SIZE])
    struct.pack_into("<I", head, 24, 16)  # payload size that does not match 5x3
    struct.pack_into("<I", head, 32, zlib.crc32(bytes(head[:32])))
    with pytest.raises(ProtocolError, match="payload size 16") as e:
        P.parse_header(bytes(head), offset=1000)
    assert e.value.offset == 1024
    m, _ = _msg()
    with pytest.raises(ProtocolError, match="truncated header") as e:
        P.parse_header(m[:20])
    assert e.value.offset == 20
    with pytest.raises(ProtocolError, match="payload is 5 bytes"):
        P.decode_frame(m[:P.HEADER_SIZE + 5])
    with pytest.raises(ProtocolError, match="trailing"):
        P.decode_frame(m + b"\0")


def test_assembler_byte_by_byte_and_stream_offsets():
    m1, p1 = _msg(1)
    m2, p2 = _msg(2)
    a = P.FrameAssembler()
    got = []
    for b in m1 + m2:
        a.feed(bytes([b]))
        got += a.frames()
    assert [f.header.frame_id for f in got] == [1, 2] and got[1].payload == p2
    assert a.offset == len(m1) + len(m2) and a.buffered == 0


def test_assembler_resyncs_after_a_bad_frame():
    good1, _ = _msg(1)
    bad, _ = _msg(2)
    bad = bytearray(bad)
    bad[P.HEADER_SIZE] ^= 1  # payload CRC
    good3, _ = _msg(3)
    a = P.FrameAssembler()
    a.feed(good1 + b"junk!" + bytes(bad) + good3)
    assert a.next_frame().header.frame_id == 1
    with pytest.raises(ProtocolError, match="bad frame magic") as e:
        a.next_frame()
    assert e.value.offset == len(good1)
    with pytest.raises(ProtocolError, match="payload CRC") as e:
        a.next_frame()
    assert e.value.offset == len(good1) + 5 + P.HEADER_SIZE
    assert a.next_frame().header.frame_id == 3
    assert a.errors == 2


def _drain(a: P.FrameAssembler) -> list:
    out = []
    for _ in range(10_000):
        try:
            f = a.next_frame()
        except ProtocolError as exc:
            assert exc.offset is not None
            continue
        if f is None:
            return out
        out.append(f)
    raise AssertionError("assembler does not make progress")


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=600), st.lists(st.integers(1, 97), max_size=30))
def test_fuzz_arbitrary_bytes_only_protocol_errors(data, cuts):
    a = P.FrameAssembler()
    pos = 0
    for c in cuts + [len(data)]:
        a.feed(data[pos:pos + c])
        pos += c
        _drain(a)
    a.feed(data[pos:])
    _drain(a)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 2 ** 32 - 1), min_size=1, max_size=4), st.lists(st.integers(1, 50), max_size=40),
       st.lists(st.tuples(st.integers(0, 10_000), st.integers(1, 255)), max_size=3))
def test_fuzz_chunked_valid_and_mutated_streams(ids, cuts, flips):
    msgs = [_msg(i % 1000, P.FMT_DEPTH_U8 if i % 2 else P.FMT_RGB888, 3, 2)[0] for i in ids]
    stream = bytearray(b"".join(msgs))
    for off, x in flips:
        stream[off % len(stream)] ^= x
    a = P.FrameAssembler()
    out, pos = [], 0
    for c in cuts:
        a.feed(stream[pos:pos + c])
        pos += c
        out += _drain(a)
    a.feed(stream[pos:])
    out += _drain(a)
    if not flips:  # untouched stream: every frame, in order, whatever the chunking
        assert [f.header.frame_id for f in out] == [i % 1000 for i in ids]
        assert a.errors == 0
    else:  # every frame that comes out is one that went in, intact
        sent = {bytes(m) for m in msgs}
        for f in out:
            h = f.header
            assert P.encode_frame(h.fmt, h.frame_id, h.t_device_us, h.width, h.height, f.payload) in sent
        assert len(out) <= len(ids)


def test_split_transfers_and_descriptors():
    m, _ = _msg(fmt=P.FMT_RGB888, w=40, h=30)
    parts = P.split_transfers(m, 512)
    assert b"".join(parts) == m and all(len(p) == 512 for p in parts[:-1]) and len(parts[-1]) <= 512
    s = P.string_descriptor("FM810")
    assert s[0] == len(s) == 12 and s[1] == 3 and s[2:].decode("utf-16-le") == "FM810"
    assert P.langid_descriptor() == bytes([4, 3, 0x09, 0x04])


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=120))
def test_fuzz_single_message_parsers(data):
    for blob in (data, P.FRAME_MAGIC + data, P.INFO_MAGIC + data):
        for parse in (P.parse_header, P.decode_frame, P.Info.unpack):
            try:
                parse(blob)
            except ProtocolError as exc:
                assert exc.offset is not None and 0 <= exc.offset <= len(blob)
        a = P.FrameAssembler()
        a.feed(blob)
        _drain(a)
