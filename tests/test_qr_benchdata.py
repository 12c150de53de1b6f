"""rigd's decoder vs plain pyzbar on real-world images (zxing / zxing-cpp blackbox sets, Apache-2.0).

The images live outside the repo (``../shared/benchdata/qr`` from the repo root);
the test skips when they are not there. The full comparison is ``bench/qr_decode.py``.
"""

from pathlib import Path

import cv2
import pytest

from rigd.qr import decode_plain
from rigd.qr.benchdata import find_root, load_cases
from tests.qr_unloaded import decode

ROOT = Path(__file__).resolve().parents[1]
DATA = find_root(ROOT)
# Small sets that hold both easy and hard cases (Shift_JIS text, camera photos, inverted codes).
SETS = ["qrcode-2", "zxingcpp-qrcode-6", "zxingcpp-qrcode-3"]


@pytest.mark.skipif(DATA is None, reason="benchdata/qr not found next to the repo (../shared/benchdata/qr)")
def test_rigd_reads_at_least_as_many_real_images_as_plain_pyzbar():
    cases = load_cases(DATA, SETS)
    assert len(cases) >= 60, f"expected the {SETS} sets, found {len(cases)} cases"
    ours = plain = 0
    for case in cases:
        bgr = cv2.imread(str(case.image), cv2.IMREAD_COLOR)
        assert bgr is not None, case.image
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        ours += any(c.text == case.expected for c in decode(rgb))
        plain += any(c.text == case.expected for c in decode_plain(rgb))
    assert ours >= plain
    assert ours > plain, (ours, plain)  # these sets include cases plain pyzbar gets wrong
