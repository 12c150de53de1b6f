"""Recording the camera's USB traffic and replaying it through the fake backend."""

import json

import numpy as np
import pytest

from drivers import tagging
from drivers.depthcam import DepthCamera
from drivers.depthcam.fake import FakeDepthCamBackend, Faults, planes_source, planes_truth_mm
from drivers.depthcam.record import load_recording, record, split_messages
from drivers.errors import ProtocolError

FIXTURE = "fixtures/depthcam/planes.npz"


def test_committed_fixture_replays_to_its_truth(root):
    rec = load_recording(root / FIXTURE)
    truth = rec.truth["depth_mm"]
    offset, per = rec.truth["mapping"]
    assert rec.n_pairs == len(truth) == 2
    be = FakeDepthCamBackend(fixture=str(root / FIXTURE))
    with DepthCamera(backend=be, depth_offset_mm=offset, depth_mm_per_level=per, timeout_s=5) as cam:
        ident = cam.identity()
        assert ident.serial == "FM810-SIM-0001" and ident.firmware == "1.4.2"
        for i in range(3):  # the replay loops over the recorded pairs
            f = cam.grab()
            k = i % 2
            assert f.frame_id == rec.truth["index"][k] and tagging.decode_u8(f.rgb) == (k, 0)
            assert np.array_equal(np.isnan(f.depth_mm), np.isnan(truth[k]))
            ok = ~np.isnan(truth[k])
            np.testing.assert_allclose(f.depth_mm[ok], truth[k][ok], atol=per / 2)
    assert (root / FIXTURE).stat().st_size < 1_000_000


def test_record_then_replay_round_trip(tmp_path):
    src = planes_source(610.0, 700.0, offset_mm=580.0, mm_per_level=0.5)
    out = record(FakeDepthCamBackend(source=src, serial="REC-1", max_transfer=100_000), tmp_path / "r.npz", 2,
                 truth={"depth_mm": planes_truth_mm(610.0, 700.0)[None]})
    rec = load_recording(out)
    # every bulk transfer kept with its original length, control replies kept by request
    assert max(len(b) for b in rec.bulk) <= 100_000 and len(rec.messages) == 4
    meta_requests = {c["bRequest"] for c in rec.control}
    assert {6, 0x01, 0x10} <= meta_requests
    with DepthCamera(backend=FakeDepthCamBackend(fixture=str(out)), depth_offset_mm=580.0,
                     depth_mm_per_level=0.5, timeout_s=5) as cam:
        assert cam.identity().serial == "REC-1"
        f = cam.grab()
    t = rec.truth["depth_mm"][0]
    np.testing.assert_allclose(f.depth_mm[~np.isnan(t)], t[~np.isnan(t)], atol=0.25)


def test_replay_applies_faults(root):
    be = FakeDepthCamBackend(fixture=str(root / FIXTURE), faults=Faults(bad_crc_at_frame=0))
    with DepthCamera(backend=be, timeout_s=5) as cam:
        with pytest.raises(ProtocolError, match="payload CRC"):
            cam.grab()
        assert cam.grab().frame_id == 1


def test_split_messages_keeps_junk_verbatim():
    from drivers.depthcam import protocol as P

    a = P.encode_frame(P.FMT_DEPTH_U8, 1, 0, 2, 2, b"abcd")
    b = P.encode_frame(P.FMT_DEPTH_U8, 2, 0, 2, 2, b"efgh")
    assert split_messages(a + b) == [a, b]
    assert split_messages(a + b"??" + b) == [a + b"??", b]
    assert b"".join(split_messages(b"xx" + a)) == b"xx" + a


def test_not_a_recording(tmp_path):
    p = tmp_path / "x.npz"
    np.savez_compressed(p, meta=np.frombuffer(json.dumps({"format": "other"}).encode(), dtype=np.uint8),
                        bulk=np.zeros(0, np.uint8), bulk_lengths=np.zeros(0, np.int64))
    with pytest.raises(ValueError, match="not a depthcam recording"):
        load_recording(p)
