"""O3D201 pure protocol: header, image blocks, stream parser, request letters, XML-RPC replies (+ fuzzing)."""

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.errors import DeviceRefused, ProtocolError
from drivers.o3d201 import protocol as p


def _block(image_type=1, seed=0, **hdr):
    rng = np.random.default_rng(seed)
    data = rng.uniform(0.3, 5.0, (50, 64)).astype(np.float32)
    h = p.Header(image_type=float(image_type), frequency_mode=2.0, timestamp_s=12.0, timestamp_us=345678.0,
                 integration_time_1=500.0, integration_time_2=2000.0, **hdr)
    return h, data, p.encode_image(h, data)


def test_block_layout_is_big_endian_header_then_row_major_pixels():
    h, data, raw = _block()
    assert len(raw) == (94 + 64 * 50) * 4 == 13176
    floats = struct.unpack(">3294f", raw)
    assert floats[0] == 13176 and floats[1] == 376 and floats[2] == 1
    assert floats[6] == 2.0 and floats[9] == 500.0 and floats[11] == 12.0 and floats[12] == 345678.0
    # pixel (row 7, col 9) sits at 94 + 7*64 + 9
    assert floats[94 + 7 * 64 + 9] == pytest.approx(float(data[7, 9]))


def test_header_roundtrip_keeps_named_and_internal_fields():
    raw = np.arange(94, dtype=np.float32) * 1.5
    h = p.Header.from_array(raw)
    assert h.data_size == 0.0 and h.image_type == 3.0 and h.error_code == 19 * 1.5 and h.trigger_mode == 23 * 1.5
    assert np.array_equal(h.to_array(), raw)
    assert p.Header.from_bytes(raw.astype(">f4").tobytes()).to_array().tolist() == raw.tolist()
    assert p.Header(timestamp_s=3, timestamp_us=250).timestamp_total_us == 3_000_250


def test_decode_image_roundtrip():
    h, data, raw = _block(image_type=3)
    img = p.decode_image(raw)
    assert img.image_type == 3 and img.header.frequency_mode == 2.0
    assert np.array_equal(img.data, data)


@pytest.mark.parametrize("chunk", [1, 7, 376, 377, 4096, 13176, 30000])
def test_stream_parser_any_chunking_gives_same_images(chunk):
    blocks = [_block(t, seed=i) for i, t in enumerate([1, 3, 1, 3])]
    stream = b"".join(b for _, _, b in blocks)
    parser = p.ImageStreamParser()
    out = []
    for i in range(0, len(stream), chunk):
        out += parser.feed(stream[i:i + chunk])
    parser.close()
    assert [im.image_type for im in out] == [1, 3, 1, 3]
    assert [im.offset for im in out] == [0, 13176, 2 * 13176, 3 * 13176]
    for im, (_, data, _) in zip(out, blocks):
        assert np.array_equal(im.data, data)


def _error(stream: bytes) -> ProtocolError:
    parser = p.ImageStreamParser()
    with pytest.raises(ProtocolError) as ei:
        parser.feed(stream)
        parser.close()
    return ei.value


def test_truncated_header_names_offset():
    _, _, good = _block()
    err = _error(good + good[:200])
    assert "truncated header" in str(err) and err.offset == 13176 + 200


def test_truncated_data_names_offset():
    _, _, good = _block()
    err = _error(good[:5000])
    assert "truncated image data" in str(err) and err.offset == 5000


def test_header_size_must_be_376():
    _, _, good = _block()
    bad = bytearray(good)
    bad[4:8] = struct.pack(">f", 94.0)
    err = _error(bytes(good + bad))
    assert "header size" in str(err) and err.offset == 13176 + 4


def test_data_size_must_match_64x50():
    _, _, good = _block()
    bad = bytearray(good)
    bad[0:4] = struct.pack(">f", 376 + 64 * 48 * 4)
    err = _error(bytes(bad))
    assert "data size" in str(err) and err.offset == 0


def test_unknown_image_type():
    _, _, good = _block()
    bad = bytearray(good)
    bad[8:12] = struct.pack(">f", 2.0)
    err = _error(bytes(bad))
    assert "image type" in str(err) and err.offset == 8


def test_nan_pixel_is_a_protocol_error_at_its_offset():
    _, _, good = _block()
    bad = bytearray(good)
    at = 376 + 4 * (10 * 64 + 20)
    bad[at:at + 4] = struct.pack(">f", math.nan)
    err = _error(bytes(bad))
    assert "row 10, col 20" in str(err) and err.offset == at


def test_nan_in_header_is_a_protocol_error():
    _, _, good = _block()
    bad = bytearray(good)
    bad[11 * 4:12 * 4] = struct.pack(">f", math.inf)
    err = _error(bytes(bad))
    assert err.offset == 44


def test_negative_pixels_are_kept_as_invalid_markers():
    h = p.Header()
    data = np.full((50, 64), -1.0, np.float32)
    assert np.array_equal(p.decode_image(p.encode_image(h, data)).data, data)


def test_parser_stays_failed_after_error():
    _, _, good = _block()
    parser = p.ImageStreamParser()
    bad = bytearray(good)
    bad[8:12] = struct.pack(">f", 99.0)
    with pytest.raises(ProtocolError):
        parser.feed(bytes(bad))
    with pytest.raises(ProtocolError):
        parser.feed(good)


def test_request_letters():
    assert p.encode_request([p.DISTANCE, p.AMPLITUDE], sync=True) == b"Di"
    assert p.encode_request([p.DISTANCE, p.AMPLITUDE], sync=False) == b"di"
    assert p.encode_request([p.CART_X, p.CART_Y, p.CART_Z], sync=True) == b"Xyz"
    assert p.encode_request([p.NORMAL_X, p.NORMAL_Y, p.NORMAL_Z], sync=False) == b"efg"
    reqs, quit_seen = p.split_requests(b"DididXyzq")
    assert reqs == [p.Request((1, 3), True), p.Request((1, 3), False), p.Request((1,), False),
                    p.Request((8, 9, 10), True)]
    assert quit_seen
    with pytest.raises(ProtocolError) as ei:
        p.split_requests(b"diw", base_offset=10)
    assert ei.value.offset == 12


def test_reply_status():
    assert p.check_reply("M", [0, 5]) == [0, 5]
    with pytest.raises(DeviceRefused) as ei:
        p.check_reply("MDAXMLTriggerImage", [2])
    assert ei.value.code == 2 and "MDAXMLTriggerImage" in str(ei.value)
    for bad in ([], None, "0", ["0"], [1.5], [True]):
        with pytest.raises(ProtocolError):
            p.check_reply("M", bad)
    assert p.parse_connect_reply([0, "4041", "O3D201AB"]) == ("4041", "O3D201AB")


def test_frontend_data_roundtrip_and_validation():
    fe = p.FrontendData(2, 0, 700, 1800, 20, 30)
    assert fe.to_params() == [0, 2, 0, 0, 700, 1800, 20, 30]
    assert p.FrontendData.from_reply(fe.to_reply()) == fe
    assert p.FrontendData(5).validate() and "modulation" in p.FrontendData(5).validate()
    assert p.FrontendData(0, 0, 0).validate()
    assert fe.validate() is None


def test_unambiguous_ranges():
    assert p.unambiguous_range_m(0) == pytest.approx(6.517, abs=1e-3)
    assert p.unambiguous_range_m(1) == pytest.approx(7.348, abs=1e-3)


# ---------------------------------------------------------------- fuzzing

_GOOD = b"".join(_block(t, seed=i)[2] for i, t in enumerate([1, 3]))


def _mutated():
    return st.tuples(st.integers(0, len(_GOOD) - 1), st.integers(0, 255)).map(
        lambda ib: _GOOD[:ib[0]] + bytes([ib[1]]) + _GOOD[ib[0] + 1:])


@settings(max_examples=150, deadline=None)
@given(data=st.one_of(st.binary(max_size=30000), _mutated(), st.binary(max_size=400).map(lambda b: _GOOD[:376] + b)),
       cuts=st.lists(st.integers(0, 30000), max_size=8))
def test_fuzz_stream_parser_only_raises_protocol_error(data, cuts):
    parser = p.ImageStreamParser()
    bounds = sorted({0, len(data), *[c for c in cuts if c < len(data)]})
    try:
        n = 0
        for a, b in zip(bounds, bounds[1:]):
            for im in parser.feed(data[a:b]):
                assert im.data.shape == (50, 64) and np.isfinite(im.data).all()
                n += 1
        parser.close()
        assert n * 13176 == len(data)
    except ProtocolError as exc:
        assert exc.offset is not None and 0 <= exc.offset <= len(data)


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=2000))
def test_fuzz_decode_image_and_header(data):
    for fn in (p.decode_image, p.Header.from_bytes):
        try:
            fn(data)
        except ProtocolError:
            pass


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=64))
def test_fuzz_split_requests(data):
    try:
        reqs, _ = p.split_requests(data)
    except ProtocolError as exc:
        assert 0 <= exc.offset < len(data)
        return
    for r in reqs:
        assert r.types and all(t in p.LETTERS for t in r.types)


_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                       lambda c: st.lists(c, max_size=10), max_leaves=20)


@settings(max_examples=200, deadline=None)
@given(_values)
def test_fuzz_reply_parsers(reply):
    for fn in (lambda r: p.check_reply("M", r), p.parse_connect_reply, lambda r: p.parse_int_reply("M", r),
               p.FrontendData.from_reply):
        try:
            fn(reply)
        except (ProtocolError, DeviceRefused):
            pass


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(width=32), min_size=94, max_size=94))
def test_fuzz_check_header(values):
    try:
        p.check_header(np.array(values, np.float32))
    except ProtocolError as exc:
        assert 0 <= exc.offset < 376
