"""The manifest of an output directory: what its parts were made with, so a restart resumes
only a run with the same arguments and refuses one with other parameters (naming which)."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from processing.errors import ProcessingError

NAME = "manifest.json"
FORMAT = "rigd-process-manifest"


def identity(params: dict, *, sessions: list[dict], rigs: list[str], triggers: str | None, chunk: int,
             calibration: str | None) -> dict:
    """Everything that changes a part file's content (not the executor, not the worker count)."""
    return dict(params=params, sessions=sessions, rigs=rigs, triggers=triggers, chunk=chunk,
                calibration=calibration)


def digest(ident: dict) -> str:
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:16]


def _first_difference(here: dict, there: dict) -> str:
    for k in here:
        if k == "params":
            for name in here["params"]:
                a, b = here["params"][name], there.get("params", {}).get(name)
                if a != b:
                    return f"parameter {name}: {a!r} in this run, {b!r} in the directory"
        elif here[k] != there.get(k):
            return f"{k}: {here[k]!r} in this run, {there.get(k)!r} in the directory"
    return "the parameters hash"


def check_or_create(work_dir: Path, ident: dict) -> str:
    """Write the manifest of a new run, or check a restart's against it; returns the hash."""
    h = digest(ident)
    m = work_dir / NAME
    if m.exists():
        try:
            doc = json.loads(m.read_text())
        except (OSError, ValueError) as exc:
            raise ProcessingError(f"{m}: unreadable manifest ({exc})", hint="remove the directory to start over")
        if doc.get("hash") != h:
            raise ProcessingError(f"-o {work_dir}: holds a run with other parameters "
                                  f"({_first_difference(ident, doc.get('identity', {}))})",
                                  hint="give a new output directory, or rerun with the same arguments")
        return h
    work_dir.mkdir(parents=True, exist_ok=True)
    tmp = m.with_name(NAME + ".tmp")
    tmp.write_text(json.dumps(dict(format=FORMAT, hash=h, identity=ident), indent=2) + "\n")
    os.replace(tmp, m)
    return h
