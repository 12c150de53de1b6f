"""Pure protocol: checksum, framing, typed parsing, the line splitter, fuzzing."""

import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.errors import ProtocolError
from drivers.trigger import protocol as P

DOC = Path(__file__).resolve().parents[1] / "drivers" / "trigger" / "PROTOCOL.md"


def crc8_bitwise_reference(data: bytes) -> int:
    # Independent formulation: polynomial long division over GF(2) of data·x^8 by x^8+x^2+x+1.
    reg = int.from_bytes(data, "big") << 8
    poly = 0x107
    for bit in range(reg.bit_length() - 1, 7, -1):
        if reg >> bit & 1:
            reg ^= poly << (bit - 8)
    return reg


def test_crc8_check_value_and_reference():
    assert P.crc8(b"123456789") == 0xF4  # the published CRC-8/SMBUS check value
    for s in (b"", b"3 ARM ", b"0 OK 0 model=x ", bytes(range(32, 127))):
        assert P.crc8(s) == crc8_bitwise_reference(s)


def test_every_example_line_in_protocol_md_is_valid():
    lines = re.findall(r"`(\d+ [A-Z?]+[^`]* \*[0-9A-F]{2})`", DOC.read_text())
    assert len(lines) >= 15
    for text in lines:
        raw = text.encode()
        fr, _ = P.parse_frame(raw)
        assert P.frame(fr.lseq, fr.verb, *fr.args) == raw + b"\n"


def test_worked_example_running_crc_matches_doc():
    doc = DOC.read_text()
    m = re.search(r"running CRC after each byte is\s+(.*?)\*\*0x([0-9A-F]{2})\*\*", doc, re.S)
    steps = [int(h, 16) for h in re.findall(r"0x([0-9A-F]{2})", m.group(1))] + [int(m.group(2), 16)]
    assert [P.crc8(b"3 ARM "[:i + 1]) for i in range(6)] == steps


def test_roundtrip_typed_messages():
    assert P.parse_controller_line(P.frame(3, "OK", 8, "a", "b")[:-1]) == P.Ack(3, 8, ("a", "b"))
    assert P.parse_controller_line(P.frame(4, "ERR", "-", 1, "checksum")[:-1]) == P.Err(4, None, 1, "checksum")
    ev = P.parse_controller_line(P.frame(65535, "TRIG", 2**32 - 1, 2**40, -17, 11)[:-1])
    assert ev == P.TrigEvent(65535, 2**32 - 1, 2**40, -17, 11)
    assert ev.flashes() == (True, True, False, True)
    assert P.parse_controller_line(P.frame(5, "EVT", 11, "encoder", "fault")[:-1]) == P.DeviceEvent(5, 11,
                                                                                                      "encoder fault")
    assert P.parse_command(P.frame(9, "MODE", "DIST", 200)[:-1]) == P.Command(9, "MODE", ("DIST", "200"))
    assert P.parse_controller_line(b"1 OK 1 *30\r") == P.Ack(1, 1, ())  # CR before LF is tolerated


def test_identity_roundtrip():
    ident = P.IdentityReply("RTC-4", "TC1", "1.2", 1, 2048, 4.5, 4, {"board": "revB"})
    ack = P.parse_controller_line(P.frame(0, "OK", 0, *P.encode_identity(ident))[:-1])
    assert P.parse_identity(ack) == ident


@pytest.mark.parametrize(("line", "offset", "what"), [
    (b"1 OK 1 *31", 8, "checksum mismatch"),
    (b"1 OK 1 *3G", 8, "hex"),
    (b"1 OK\x001 *30", 4, "non-printable"),
    (b"1 OK 1", 3, "suffix"),
    (b"1  OK 1 *30", None, "double space"),
    (b"x OK 1 *30", 0, "sequence"),
    (b"70000 OK 1 *30", 0, "sequence"),
])
def test_bad_lines_raise_protocol_error_with_offset(line, offset, what):
    # Re-checksum lines whose fault is elsewhere, so that exactly the intended fault is hit.
    if what in ("double space", "sequence"):
        body = line[:-2]
        line = body + b"%02X" % P.crc8(body[:-1])
    with pytest.raises(ProtocolError) as ei:
        P.parse_controller_line(line)
    assert what in str(ei.value)
    if offset is not None:
        assert ei.value.offset == offset


def test_unknown_verbs_and_argument_counts():
    with pytest.raises(ProtocolError, match="unknown controller verb"):
        P.parse_controller_line(P.frame(1, "HELLO")[:-1])
    with pytest.raises(ProtocolError, match="unknown command") as ei:
        P.parse_command(P.frame(12, "JUMP")[:-1])
    assert ei.value.offset == 3
    with pytest.raises(ProtocolError, match="takes 2 arguments"):
        P.parse_command(P.frame(1, "FLASH", 1)[:-1])
    with pytest.raises(ProtocolError, match="exactly 4"):
        P.parse_controller_line(P.frame(1, "TRIG", 1, 2, 3, 4, 5)[:-1])


def test_over_long_line_is_an_error_and_stream_recovers():
    s = P.LineSplitter()
    good = P.frame(1, "OK", 1)
    out = s.feed(b"A" * 300) + s.feed(b"B" * 10 + b"\n" + good)
    assert isinstance(out[0], ProtocolError) and out[0].offset == 0
    assert out[1:] == [good[:-1]]
    with pytest.raises(ValueError):
        P.frame(1, "EVT", 15, "x" * 200)


def test_splitter_offsets_point_at_the_long_line():
    s = P.LineSplitter(max_line=16)
    out = s.feed(b"short\n" + b"y" * 40 + b"\nok\n")
    assert out[0] == b"short" and isinstance(out[1], ProtocolError) and out[1].offset == 6 and out[2] == b"ok"


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=200))
def test_fuzz_parsers_only_raise_protocol_error(data):
    for parse in (P.parse_controller_line, P.parse_command):
        try:
            parse(data)
        except ProtocolError as exc:
            assert exc.offset is None or 0 <= exc.offset <= max(len(data), P.MAX_LINE)


_token = st.text(alphabet=st.characters(min_codepoint=0x21, max_codepoint=0x7E), min_size=1, max_size=8)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 65535), st.sampled_from(["OK", "TRIG", "EVT", "ERR", "ZZ"]),
                          st.lists(_token, max_size=5)), max_size=12),
       st.lists(st.integers(1, 40), min_size=1, max_size=30),
       st.lists(st.integers(0, 500), max_size=3),
       st.binary(max_size=60))
def test_fuzz_splitter_any_chunking_same_lines(frames, cuts, noise_at, noise):
    lines = []
    for lseq, verb, args in frames:
        try:
            lines.append(P.frame(lseq, verb, *args))
        except ValueError:
            pass  # too long for the protocol: not a valid line to send
    stream = b"".join(lines)
    # Reference: whole-stream split; any chunking must give the same items.
    ref = P.LineSplitter().feed(stream)
    assert ref == [ln[:-1] for ln in lines]
    s, got, pos, i = P.LineSplitter(), [], 0, 0
    while pos < len(stream):
        step = cuts[i % len(cuts)]
        got += s.feed(stream[pos:pos + step])
        pos, i = pos + step, i + 1
    assert got == ref
    # With garbage spliced in: nothing but bytes / ProtocolError comes out, and parsing never crashes.
    dirty = bytearray(stream)
    for at in noise_at:
        dirty[min(at, len(dirty)):min(at, len(dirty))] = noise
    for item in P.LineSplitter().feed(bytes(dirty)):
        assert isinstance(item, (bytes, ProtocolError))
        if isinstance(item, bytes):
            assert b"\n" not in item and len(item) < P.MAX_LINE
            try:
                P.parse_controller_line(item)
            except ProtocolError:
                pass
