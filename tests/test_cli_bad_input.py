"""Every command x the bad inputs a hostile try-out found (issue 14): the exit code the README's table
gives, exactly one line on stderr, no traceback, and no file changed or left behind.

Commands run in-process through the real entry point (``rigd.cli.main``, as the console script
does) so the sweep stays quick; a traceback would escape as an exception and fail the case.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rigd.session import RigFrame, RigSpec, SessionSpec, SessionWriter, TriggerRecord

EXAMPLE = Path(__file__).resolve().parents[1] / "systemd" / "rigd.example.toml"


def _session(directory: Path, row: str) -> Path:
    spec = SessionSpec(row_id=row, rigs=[RigSpec(name="rig0", colour_shape=(12, 20, 3))])
    w = SessionWriter(directory, spec, min_free_mb=0)
    w.start()
    for i in range(3):
        w.submit(TriggerRecord(i, i, i, position_mm=50.0 * i),
                 {"rig0": RigFrame(colour=np.full((12, 20, 3), 40 * i, np.uint8),
                                   tof_distance=np.full((50, 64), 0.7, np.float32))})
    w.set_plant(0, "P-1", "rig0", 0, 2, 3, 1.0)
    return Path(w.close())


def _serve(mode: str):
    """A TCP server that is not an O3D201: ``drip`` trickles bytes, ``garbage`` answers nonsense."""
    lst = socket.socket()
    lst.bind(("127.0.0.1", 0))
    lst.listen(8)
    stop = threading.Event()

    def one(c):
        try:
            c.recv(65536)
            if mode == "drip":
                for ch in b"HTTP/1.0 200 OK\r\n" * 20:
                    if stop.wait(0.5):
                        break
                    c.send(bytes([ch]))
            else:
                c.sendall(b"HTTP/1.0 200 OK\r\nContent-Type: text/xml\r\nContent-Length: 32\r\n\r\n"
                          b"\x1b[2J\x1b]0;pwned\x07\x00\xff<<not xml>>" + b"\x9b" * 6)
        except OSError:
            pass
        finally:
            c.close()

    def loop():
        lst.settimeout(0.2)
        while not stop.is_set():
            try:
                c, _ = lst.accept()
            except OSError:
                continue
            threading.Thread(target=one, args=(c,), daemon=True).start()

    threading.Thread(target=loop, daemon=True).start()
    return lst.getsockname()[1], lambda: (stop.set(), lst.close())


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    from rigd.cli import main
    from rigd.demo.trolley import truth_calibration
    from rigd.sim.params import TrolleyParams

    root = tmp_path_factory.mktemp("sweep")
    sess = root / "sessions"
    s = _session(sess, "R1")
    other = _session(root / "other", "R2")
    (root / "link.h5").symlink_to(s)
    os.link(s, root / "hard.h5")
    (root / "notes.txt").write_text("not yours\n")
    damaged = root / "damaged.h5"
    shutil.copy(s, damaged)
    os.truncate(damaged, damaged.stat().st_size * 2 // 3)
    cal = truth_calibration(TrolleyParams()).save(root / "c.json")
    (root / "outdir").mkdir()
    with pytest.raises(SystemExit) as e:
        main(["sim", "board", "--out", str(root / "B"), "--rig", "rig0", "--z", "60:80:20", "--seed", "1"])
    assert e.value.code == 0
    shutil.copytree(root / "B", root / "BN")
    nan_frame = next((root / "BN").rglob("shot0_tof_distance.npy"))
    np.save(nan_frame, np.full((50, 64), np.nan, np.float32))
    (root / "unreadable.png").write_bytes(b"\x89PNG not really")
    base = EXAMPLE.read_text()
    (root / "cal-missing.toml").write_text(f'calibration = "{root / "nope.json"}"\n' + base)
    (root / "cal-notcal.toml").write_text(f'calibration = "{root / "notes.txt"}"\n' + base)
    (root / "fsync.toml").write_text(base.replace("fsync_every = 20", "fsync_every = 1e20"))
    ro = root / "ro"
    ro.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(ro)],
                             capture_output=True).returncode == 0
    drip_port, stop_drip = _serve("drip")
    junk_port, stop_junk = _serve("garbage")
    yield {"root": root, "S": s, "O": other, "D": damaged, "cal": cal, "ro": ro if mounted else None,
           "drip": drip_port, "junk": junk_port}
    stop_drip()
    stop_junk()
    if mounted:
        subprocess.run(["umount", "-l", str(ro)], check=False)


def _tree(root: Path) -> dict:
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for n in dirnames + filenames:
            p = Path(dirpath) / n
            st = p.lstat()
            out[str(p.relative_to(root))] = (st.st_size, st.st_mtime_ns, st.st_ino)
    return out


# (id, argv with {placeholders}, exit code, text the one line must contain)
CASES = [
    # 1. the raw session is never written; nor another session or a foreign file
    ("process-o-self", ["process", "{S}", "-o", "{S}"], 2, "is the session itself"),
    ("process-o-symlink", ["process", "{S}", "-o", "{root}/link.h5"], 2, "is the session itself"),
    ("process-o-hardlink", ["process", "{S}", "-o", "{root}/hard.h5"], 2, "is the session itself"),
    ("process-o-other-session", ["process", "{S}", "-o", "{O}"], 2, "is a rigd session"),
    ("process-o-foreign-file", ["process", "{S}", "-o", "{root}/notes.txt"], 2, "is not a rigd results file"),
    # 4. label: the QR label format; never into a damaged file
    ("label-bad-id", ["session", "label", "{S}", "--trigger", "1", "--plant", "a b;rm"], 2, "not a plant label"),
    ("label-damaged", ["session", "label", "{D}", "--trigger", "1", "--plant", "P-2"], 2, "damaged"),
    # 9. tracebacks before
    ("solve-o-readonly", ["calibrate", "solve", "{root}/B", "-o", "{ro}/c.json"], 2, "cannot write there"),
    ("solve-o-directory", ["calibrate", "solve", "{root}/B", "-o", "{root}/outdir"], 2, "is a directory"),
    ("report-o-readonly", ["calibrate", "report", "{cal}", "-o", "{ro}/r.png"], 2, "cannot write there"),
    ("board-baseline-0", ["sim", "board", "--out", "{root}/nb", "--rig", "rig0", "--z", "40:50:10",
                          "--baseline", "0"], 2, "--baseline"),
    ("board-f-nan", ["sim", "board", "--out", "{root}/nb", "--rig", "rig0", "--z", "40:50:10", "--f", "nan"], 2,
     "--f: nan"),
    ("board-x0-nan", ["sim", "board", "--out", "{root}/nb", "--rig", "rig0", "--z", "40:50:10", "--x0", "nan"], 2,
     "--x0"),
    ("board-tof-f-inf", ["sim", "board", "--out", "{root}/nb", "--rig", "rig0", "--z", "40:50:10",
                         "--tof-f", "inf"], 2, "--tof-f"),
    ("scene-tof-f-inf", ["sim", "scene", "--out", "{root}/ns", "--tof-f", "inf", "--triggers", "1"], 2, "--tof-f"),
    ("demo-seed-negative", ["demo", "--seed", "-1", "--triggers", "2", "--out", "{root}/nd"], 2, "--seed"),
    # 10. silent nonsense before
    ("board-f-negative", ["sim", "board", "--out", "{root}/nb", "--rig", "rig0", "--f", "-5"], 2, "--f"),
    ("board-f-zero", ["sim", "board", "--out", "{root}/nb", "--rig", "rig0", "--f", "0"], 2, "--f"),
    ("board-gain-negative", ["sim", "board", "--out", "{root}/nb", "--rig", "rig0", "--tof-gain", "-1"], 2,
     "--tof-gain"),
    ("board-z-far", ["sim", "board", "--out", "{root}/nb", "--rig", "rig0", "--z", "5000:5001:1"], 2, "too far"),
    ("scene-x0-nan", ["sim", "scene", "--out", "{root}/ns", "--x0", "nan", "--triggers", "1"], 2, "--x0"),
    ("solve-nan-tof", ["calibrate", "solve", "{root}/BN", "-o", "{root}/cn.json"], 2, "NaN"),
    ("config-cal-missing", ["config", "check", "{root}/cal-missing.toml"], 2, "calibration"),
    ("config-cal-not-calibration", ["config", "check", "{root}/cal-notcal.toml"], 2, "calibration"),
    ("config-fsync-huge", ["config", "check", "{root}/fsync.toml"], 2, "storage.fsync_every"),
    # 11. hangs before
    ("board-z-millions", ["sim", "board", "--out", "{root}/nb", "--rig", "rig0", "--z", "40:100000:0.001"], 2,
     "at most 200"),
    ("probe-drip", ["devices", "probe", "o3d201", "--host", "127.0.0.1", "--xmlrpc-port", "{drip}",
                    "--timeout", "2"], 1, "within 2 s"),
    # 12. messages
    ("probe-garbage", ["devices", "probe", "o3d201", "--host", "127.0.0.1", "--xmlrpc-port", "{junk}",
                       "--timeout", "2"], 1, "--xmlrpc-port"),
    ("probe-unresolvable", ["devices", "probe", "o3d201", "--host", "no-such-camera.invalid", "--timeout", "2"], 1,
     "does not resolve"),
    ("preview-o-readonly", ["session", "preview", "{S}", "-o", "{ro}/x.png"], 2, "cannot write there"),
    ("check-damaged", ["session", "check", "{D}"], 1, "truncated"),
    # 13. exit codes as the table says
    ("scan-start-bad-row", ["scan", "start", "--row", "bad row!", "--socket", "{root}/no.sock"], 2, "row:"),
    ("qr-unreadable", ["qr", "decode", "{root}/unreadable.png"], 2, "unreadable.png"),
    ("process-damaged", ["process", "{D}", "-o", "{root}/res.h5"], 2, "damaged"),
    ("info-damaged", ["session", "info", "{D}"], 2, "truncated"),
]


@pytest.mark.parametrize("name,argv,code,text", CASES, ids=[c[0] for c in CASES])
def test_bad_input(ws, capfd, name, argv, code, text):
    from rigd.cli import main

    if any("{ro}" in a for a in argv) and ws["ro"] is None:
        pytest.skip("no read-only mount here (needs root)")
    args = [a.format(**ws) for a in argv]
    before = _tree(ws["root"])
    capfd.readouterr()
    t0 = time.monotonic()
    with pytest.raises(SystemExit) as e:
        main(args)
    took = time.monotonic() - t0
    out, err = capfd.readouterr()
    lines = err.strip().splitlines()
    assert e.value.code == code, (e.value.code, err)
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert text in lines[0], lines[0]
    assert lines[0].isprintable(), repr(lines[0])  # no raw control bytes from a device reach the terminal
    if name == "check-damaged":
        assert lines[0].count(str(ws["D"])) == 1  # the path is named once
    if name.startswith("preview"):
        assert "damaged" not in lines[0]  # an unwritable output is not the session's fault
    if name == "probe-drip":
        assert took < 15  # --timeout bounds the whole exchange, not each byte
    assert _tree(ws["root"]) == before  # nothing changed, nothing left behind


def test_info_says_recovered_once(ws, tmp_path, capfd):
    from rigd.cli import main

    s = tmp_path / "s.h5.partial"
    shutil.copy(ws["S"], s)
    import h5py

    with h5py.File(s, "r+") as f:  # a closed file renamed back: recover marks it recovered
        st = f["status"][0]
        st["state"] = 0
        f["status"][0] = st
    with pytest.raises(SystemExit) as e:
        main(["session", "recover", str(s)])
    assert e.value.code == 0
    capfd.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["session", "info", str(tmp_path / "s.h5")])
    out, _ = capfd.readouterr()
    assert e.value.code == 0
    assert "recovered" in out and "recovered, recovered" not in out
