import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


@pytest.fixture
def root() -> Path:
    return ROOT


def run_cli(*args: str, env: dict | None = None, timeout: float = 60):
    """Run the real `rigd` console entry point in a subprocess; returns CompletedProcess."""
    import subprocess

    e = dict(os.environ)
    if env:
        e.update(env)
    return subprocess.run([sys.executable, "-m", "rigd", *args], capture_output=True, text=True,
                          env=e, timeout=timeout, cwd=ROOT)


def wait_for(pred, timeout: float, what: str) -> None:
    """Poll ``pred`` (a condition another process makes true, e.g. a file appearing) until a deadline."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def cli():
    return run_cli
