"""`rigd process --follow`: a session processed while it is written equals the batch run of it closed."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from processing.results import comparable, read_results
from rigd.demo.run import run_demo
from rigd.session import RigFrame, RigSpec, SessionSpec, SessionWriter, TriggerRecord, open_session
from tests.conftest import ROOT, wait_for

pytestmark = pytest.mark.slow


def test_follow_processes_pairs_as_they_come_and_equals_batch(tmp_path):
    run_demo(tmp_path / "demo", triggers=3, seed=3, quiet=True, preview=False, depthcam=False)
    src = open_session(next((tmp_path / "demo" / "sessions").glob("*.h5")))
    rd = src.rig("rig0")
    spec = SessionSpec(row_id="FOLLOW", calibration_json=json.dumps(src.calibration), trigger_mode="time",
                       rigs=[RigSpec(name="rig0", colour_shape=rd.colour(0).shape)])
    pos = src.triggers["position_mm"]

    w = SessionWriter(tmp_path / "live", spec)
    path = w.start()

    def write(i):
        w.submit(TriggerRecord(index=i, t_monotonic_ns=i, t_utc_ns=i, position_mm=float(pos[i])),
                 {"rig0": RigFrame(colour=rd.colour(i), tof_distance=rd.tof_distance(i), t_ns=i)})

    out = tmp_path / "follow.h5"
    parts = out.with_name(out.name + ".parts")
    try:
        write(0)
        write(1)
        assert w.wait_committed(2, 30)
        env = dict(os.environ, NUMBA_NUM_THREADS="1")
        p = subprocess.Popen([sys.executable, "-m", "rigd", "process", "--follow", str(path), "-o", str(out),
                              "--rig", "rig0", "--json"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        # Trigger 0 (partner 1 committed) is processed while the session is still being written ...
        wait_for(lambda: any(parts.rglob("rig0_000000-000001.h5")) or p.poll() is not None, 240, "trigger 0")
        assert p.poll() is None, p.stderr.read()
        # ... trigger 1 waits for its partner
        assert not any(parts.rglob("rig0_000001-000002.h5"))
        write(2)
    finally:
        w.close()
    stdout, stderr = p.communicate(timeout=240)
    assert p.returncode == 0, stderr
    s = json.loads(stdout)
    assert "SCHED_IDLE" in s["follow"]["priority"]
    assert s["follow"]["triggers"] == 3 and s["triggers"] == [0, 3]
    assert not parts.exists()  # merged; the work directory is gone

    closed = w.final_path  # the writer renamed <id>.h5.partial on close
    assert closed.exists() and not path.exists()
    batch = tmp_path / "batch.h5"
    r = subprocess.run([sys.executable, "-m", "rigd", "process", str(closed), "-o", str(batch), "--rig", "rig0", "--chunk", "1",
                        "--workers", "0"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr
    f, b = comparable(read_results(out)), comparable(read_results(batch))
    assert [(x[0], x[1], x[2]) for x in f["images"]] == [(b"rig0", 0, 1), (b"rig0", 1, 2), (b"rig0", 2, 1)]
    assert f["attrs"]["session"] == str(closed)
    assert f == b
