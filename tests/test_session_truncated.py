"""A crashed session whose end was cut off (issue 14, item 5): `session check` names the truncation,
`session recover` keeps every trigger whose data is still in the file."""

import os
import subprocess
import sys
import textwrap

import numpy as np

from rigd.session import open_session

CRASH = textwrap.dedent("""
    import os, sys
    import numpy as np
    from rigd.session import RigFrame, RigSpec, SessionSpec, SessionWriter, TriggerRecord
    w = SessionWriter(sys.argv[1], SessionSpec(row_id="CUT", rigs=[RigSpec(name=f"rig{k}") for k in range(2)]),
                      min_free_mb=0)
    print(w.start(), flush=True)
    for i in range(6):
        rng = np.random.default_rng(i)
        w.submit(TriggerRecord(i, i, i), {f"rig{k}": RigFrame(
            colour=rng.integers(0, 255, (480, 1280, 3), dtype=np.uint8),
            tof_distance=np.full((50, 64), 0.5 + i, np.float32)) for k in range(2)})
        w.wait_committed(i + 1, 30)
    os._exit(0)  # a crash: nothing closed
""")


def _crashed_and_cut(tmp_path, cut: int) -> str:
    r = subprocess.run([sys.executable, "-c", CRASH, str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    partial = r.stdout.strip()
    size = os.path.getsize(partial)
    os.truncate(partial, size - cut)
    return partial


def test_truncated_crash_named_by_check_and_recovered_up_to_the_cut(tmp_path, cli):
    partial = _crashed_and_cut(tmp_path, 100_000)
    chk = cli("session", "check", partial)
    assert chk.returncode == 1 and "truncated" in chk.stderr and "100000 bytes missing" in chk.stderr, chk.stderr
    assert "Traceback" not in chk.stderr
    rec = cli("session", "recover", partial)
    assert rec.returncode == 0, rec.stderr
    assert "truncated" in rec.stdout and "recovered 5 intact triggers" in rec.stdout, rec.stdout
    final = partial[: -len(".partial")]
    assert cli("session", "check", final).returncode == 0
    with open_session(final) as r:
        assert r.n_triggers == 5 and r.info.recovered
        for i in range(5):  # every kept trigger is the data that was written, bit for bit
            rng = np.random.default_rng(i)
            assert (r.rig("rig0").colour(i) == rng.integers(0, 255, (480, 1280, 3), dtype=np.uint8)).all()
            assert float(r.rig("rig0").tof_distance(i)[0, 0]) == 0.5 + i
    assert sorted(os.listdir(tmp_path)) == [os.path.basename(final)]  # no lock, no reserve left behind


def test_cut_into_the_metadata_says_nothing_can_be_recovered(tmp_path, cli):
    # keep only the first 4 KB: the superblock survives, the objects it points at do not
    r = subprocess.run([sys.executable, "-c", CRASH, str(tmp_path)], capture_output=True, text=True, timeout=120)
    partial = r.stdout.strip()
    os.truncate(partial, 4096)
    rec = cli("session", "recover", partial)
    assert rec.returncode == 1 and "Traceback" not in rec.stderr
    assert len(rec.stderr.strip().splitlines()) == 1, rec.stderr
    assert "nothing can be recovered" in rec.stderr or "truncated" in rec.stderr, rec.stderr
