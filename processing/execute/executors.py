"""Executors: run a list of tasks with bounded retries; each yields (task, result, error).

- ``InlineExecutor``: in this process (``--follow``, tests, the API default).
- ``PoolExecutor``: the embedded default, a stdlib process pool sized to the machine (bench/
  process_scale.py measured it against a ``distributed.LocalCluster``; the pool needs no extra
  dependency and starts faster). Workers start with ``spawn`` (no h5py state forked from the
  parent), one numba thread each (a worker per core is the parallelism), and die with the parent.
- ``DaskExecutor``: an existing Dask cluster (``--scheduler tcp://HOST:PORT``, extra rigd[scale]).

``error`` is None on success, else the last failure's one-line text after ``retries`` retries.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Iterator

from processing.errors import ProcessingError


class ExecutorError(ProcessingError):
    """The executor itself failed (scheduler unreachable, extra missing): exit 1, not bad input."""

    exit_code = 1


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"


def machine_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


class InlineExecutor:
    name = "inline"

    def run(self, fn: Callable, tasks: list, retries: int) -> Iterator[tuple]:
        for t in tasks:
            for attempt in range(retries + 1):
                try:
                    yield t, fn(t), None
                    break
                except Exception as exc:  # noqa: BLE001 - reported per task, the others go on
                    if attempt == retries:
                        yield t, None, _one_line(exc)


def _worker_init() -> None:
    """In each pool worker: one numba thread, die with the parent (a SIGKILLed parent leaves none)."""
    os.environ["NUMBA_NUM_THREADS"] = "1"
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
        if os.getppid() == 1:  # the parent died before prctl took effect
            os._exit(1)
    except OSError:
        pass


class PoolExecutor:
    def __init__(self, workers: int | None = None):
        self.workers = workers or machine_workers()
        self.name = f"local pool of {self.workers} process{'es' if self.workers > 1 else ''}"

    def run(self, fn: Callable, tasks: list, retries: int) -> Iterator[tuple]:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool

        attempts = {t: 0 for t in tasks}
        pending = list(tasks)
        while pending:
            # A worker killed mid-task breaks the whole pool: start a new one for what is left.
            with ProcessPoolExecutor(min(self.workers, len(pending)), mp_context=mp.get_context("spawn"),
                                     initializer=_worker_init) as ex:
                futs = {ex.submit(fn, t): t for t in pending}
                pending = []
                for f in as_completed(futs):
                    t = futs[f]
                    try:
                        yield t, f.result(), None
                        continue
                    except BrokenProcessPool as exc:
                        err = "a worker process died (killed, or out of memory)"
                        _ = exc
                    except Exception as exc:  # noqa: BLE001
                        err = _one_line(exc)
                    attempts[t] += 1
                    if attempts[t] > retries:
                        yield t, None, err
                    else:
                        pending.append(t)
            order = {t: i for i, t in enumerate(tasks)}
            pending.sort(key=order.__getitem__)


class DaskExecutor:
    CONNECT_TIMEOUT_S = 5

    def __init__(self, address: str):
        self.address = address
        self.name = f"Dask cluster {address}"

    def run(self, fn: Callable, tasks: list, retries: int) -> Iterator[tuple]:
        try:
            from distributed import Client, as_completed
        except ImportError:
            raise ExecutorError("--scheduler needs Dask: pip install 'rigd[scale]'") from None
        try:
            client = Client(self.address, timeout=self.CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ExecutorError(f"--scheduler {self.address}: cannot reach the Dask scheduler "
                                f"({_one_line(exc)})",
                                hint="start it (`dask scheduler`) or check the address and port") from None
        try:
            run_id = uuid.uuid4().hex[:8]  # fresh keys: never a result cached from an earlier run
            futs = {client.submit(fn, t, key=f"rigd-{t.key.replace('/', '-')}-{run_id}", retries=retries,
                                  pure=False): t for t in tasks}
            for f in as_completed(list(futs)):
                t = futs[f]
                if f.status == "finished":
                    yield t, f.result(), None
                else:
                    try:
                        exc = f.exception()
                    except Exception as e:  # noqa: BLE001 - e.g. a cancelled future
                        exc = e
                    yield t, None, _one_line(exc)
        finally:
            client.close()


def make_executor(scheduler: str | None, workers: int | None):
    if scheduler:
        return DaskExecutor(scheduler)
    if workers == 0:
        return InlineExecutor()
    return PoolExecutor(workers)
