"""Processing at scale: a real Dask cluster on loopback, a killed worker, a SIGKILLed parent,
bounded retries, and the refusals (unreachable scheduler, mixed trolleys, live session, other params).

Sessions are small demo rows; only rig0 and triggers 0..1 are processed (4 images per run)
so each run takes seconds. Results are compared with ``processing.results.comparable``:
every row and value except the timing columns (depth_s, area_s) and created_utc.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest

from processing.results import comparable, read_results
from rigd.demo.run import run_demo
from tests.conftest import ROOT, wait_for

pytestmark = pytest.mark.slow
ARGS = ["--rig", "rig0", "--triggers", "0:2", "--chunk", "1"]
N_TASKS = 4  # 2 sessions x 1 rig x 2 triggers, one trigger per task


def _session(base: Path, name: str, seed: int) -> Path:
    run_demo(base / name, triggers=3, seed=seed, quiet=True, preview=False, depthcam=False, row=f"R{name}")
    return next((base / name / "sessions").glob("*.h5"))


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    base = tmp_path_factory.mktemp("scale")
    return [_session(base, "s1", 1), _session(base, "s2", 2)]


def _rigd(*args, **kw):
    return [sys.executable, "-m", "rigd", "process", *map(str, args)]


def _run(*args, timeout=300):
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    return subprocess.run(_rigd(*args), capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env)


def _results(out: Path, sessions) -> list[dict]:
    docs = []
    for s in sessions:
        d = comparable(read_results(out / f"{s.stem}.results.h5"))
        d["attrs"].pop("params_hash")  # differs only with --chunk, which these runs share anyway
        docs.append(d)
    return docs


@pytest.fixture(scope="module")
def reference(sessions, tmp_path_factory):
    """The embedded default (local process pool), uninterrupted."""
    out = tmp_path_factory.mktemp("ref") / "out"
    r = _run(*sessions, "-o", out, *ARGS, "--json")
    assert r.returncode == 0, r.stderr
    run = json.loads(r.stdout)
    assert run["tasks"] == dict(total=N_TASKS, done_before=0, ran=N_TASKS, failed=0)
    assert run["executor"].startswith("local pool")
    res = _results(out, sessions)
    for d, s in zip(res, sessions):
        im = d["images"]
        assert [(x[0], x[1]) for x in im] == [(b"rig0", 0), (b"rig0", 1)]  # plan order
        assert d["attrs"]["session"] == str(s)
    assert sum(len(d["leaves"]) for d in res) > 0
    return out, res


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cluster(tmp_path):
    """A real `dask scheduler` and two `dask worker`s (one thread, no nanny) on loopback."""
    pytest.importorskip("distributed")
    from distributed import Client

    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    bin_ = Path(sys.executable).parent
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    procs = [subprocess.Popen([str(bin_ / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], env=env, cwd=tmp_path,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        for _ in range(2):
            procs.append(subprocess.Popen([str(bin_ / "dask"), "worker", addr, "--nthreads", "1", "--no-nanny",
                                           "--no-dashboard", "--host", "127.0.0.1"], env=env, cwd=ROOT,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with Client(addr, timeout=30) as c:
            c.wait_for_workers(2, timeout=60)
        yield addr, procs[1:]
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_dask_cluster_equals_embedded_default_even_when_a_worker_dies(sessions, reference, cluster, tmp_path):
    addr, workers = cluster
    out1 = tmp_path / "dask1"
    r = _run(*sessions, "-o", out1, *ARGS, "--scheduler", addr, "--json")
    assert r.returncode == 0, r.stderr
    run = json.loads(r.stdout)
    assert run["executor"] == f"Dask cluster {addr}" and run["tasks"]["ran"] == N_TASKS
    assert _results(out1, sessions) == reference[1]

    # Kill one worker (SIGKILL) once the first task is in: the cluster reschedules its work.
    out2 = tmp_path / "dask2"
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    p = subprocess.Popen(_rigd(*sessions, "-o", out2, *ARGS, "--scheduler", addr, "--json"), cwd=ROOT, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for(lambda: any((out2 / "parts").rglob("*.h5")) or p.poll() is not None, 240, "the first part file")
    done_at_kill = len(list((out2 / "parts").rglob("*.h5")))
    workers[0].send_signal(signal.SIGKILL)
    stdout, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, stderr
    assert done_at_kill < N_TASKS, "the run finished before the worker was killed"
    assert workers[0].wait(timeout=10) == -signal.SIGKILL
    assert json.loads(stdout)["tasks"]["failed"] == 0
    assert _results(out2, sessions) == reference[1]


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        kids += [int(x) for x in (task / "children").read_text().split()]
    return kids


def test_sigkilled_parent_resumes_only_missing_tasks(sessions, reference, tmp_path):
    out = tmp_path / "out"
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    p = subprocess.Popen(_rigd(*sessions, "-o", out, *ARGS, "--workers", "1"), cwd=ROOT, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wait_for(lambda: any((out / "parts").rglob("*.h5")) or p.poll() is not None, 240, "the first part file")
    assert p.poll() is None, p.stderr.read()
    workers = _children(p.pid)
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=10)
    # The pool's workers die with their parent (PR_SET_PDEATHSIG): nothing writes behind our back.
    wait_for(lambda: not any(Path(f"/proc/{w}").exists() for w in workers), 10, "the workers to exit")
    before = {q: q.stat().st_mtime_ns for q in (out / "parts").rglob("*.h5")}
    assert 1 <= len(before) < N_TASKS
    r = _run(*sessions, "-o", out, *ARGS, "--json")
    assert r.returncode == 0, r.stderr
    t = json.loads(r.stdout)["tasks"]
    assert t == dict(total=N_TASKS, done_before=len(before), ran=N_TASKS - len(before), failed=0)
    assert {q: q.stat().st_mtime_ns for q in before} == before  # finished parts were not redone
    assert _results(out, sessions) == reference[1]
    # A third run with the same arguments is a no-op with the same results.
    r = _run(*sessions, "-o", out, *ARGS, "--json")
    assert json.loads(r.stdout)["tasks"]["ran"] == 0
    assert _results(out, sessions) == reference[1]


def test_failing_task_is_retried_then_reported_and_the_others_complete(sessions, tmp_path, monkeypatch):
    import processing.runner as runner
    from processing.execute.executors import InlineExecutor
    from processing.execute.run import run_processing

    calls = []

    def seam(reader, cal, jobs, params, **kw):  # stands in for the image stage: fast, one task fails
        calls.append((reader.path, jobs[0].trigger))
        if reader.path == sessions[1] and jobs[0].trigger == 1:
            raise RuntimeError("simulated stage failure")
        return {"leaves": [], "images": [dict(j.as_dict(), n_leaves=0, depth_s=0.0, area_s=0.0, tof_share=1.0,
                                              occluded_share=0.0, status=j.status) for j in jobs]}

    monkeypatch.setattr(runner, "process_jobs", seam)
    run = run_processing(sessions, tmp_path / "out", rigs=["rig0"], triggers="0:2", chunk=1,
                         executor=InlineExecutor(), retries=2)
    assert calls.count((sessions[1], 1)) == 3  # 1 + 2 retries, then reported
    assert run["failed"] == [dict(session=str(sessions[1]), rig="rig0", triggers=[1, 1],
                                  error="RuntimeError: simulated stage failure")]
    assert run["tasks"] == dict(total=4, done_before=0, ran=3, failed=1)
    assert [s["session"] for s in run["sessions"]] == [str(sessions[0])]  # complete sessions are merged
    assert (tmp_path / "out" / f"{sessions[0].stem}.results.h5").exists()
    assert not (tmp_path / "out" / f"{sessions[1].stem}.results.h5").exists()


def _one_line(r, code):
    assert r.returncode == code, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    return r.stderr


def test_unreachable_scheduler_clear_message_within_10_s(sessions, tmp_path):
    t0 = time.monotonic()
    r = _run(sessions[0], "-o", tmp_path / "o", *ARGS, "--scheduler", f"tcp://127.0.0.1:{_free_port()}",
             timeout=60)
    assert time.monotonic() - t0 < 10
    err = _one_line(r, 1)
    assert "cannot reach the Dask scheduler" in err and "127.0.0.1" in err


def test_refusals_name_the_problem(sessions, reference, tmp_path):
    # sessions from different trolleys: a copy with one rig fewer
    other = tmp_path / "other.h5"
    shutil.copy(sessions[1], other)
    with h5py.File(other, "r+") as f:
        rigs = json.loads(f.attrs["rigs"])
        del f[f"rigs/{rigs[-1]}"]
        f.attrs["rigs"] = json.dumps(rigs[:-1])
    err = _one_line(_run(sessions[0], other, "-o", tmp_path / "o1", *ARGS), 2)
    assert "different trolleys" in err and str(other) in err and rigs[-1] in err

    # a session still open for writing, without --follow
    live = tmp_path / "live.h5"
    shutil.copy(sessions[0], live)
    with h5py.File(live, "r+") as f:
        st = f["status"][0]
        st["state"] = 0  # writing
        f["status"][0] = st
    err = _one_line(_run(live, "-o", tmp_path / "o2", *ARGS), 2)
    assert "still open for writing" in err and "--follow" in err
    assert not (tmp_path / "o2").exists()

    # an output directory of a run with other parameters
    params = tmp_path / "p.json"
    params.write_text(json.dumps({"T_d": 25}))
    err = _one_line(_run(*sessions, "-o", reference[0], *ARGS, "--params", params), 2)
    assert "parameter T_d: 25.0 in this run, 20.0 in the directory" in err
