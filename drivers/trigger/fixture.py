"""The trigger-controller fixture format: the lines exchanged on the wire, as JSONL.

One JSON object per line:

- line 1, header: ``{"format": "rigd-trigger-log", "version": 1, "created_utc": …, "source": …, "note": …}``
- then one record per line on the wire: ``{"t_ns": <host ns since the first record>,
  "dir": "h2d" | "d2h", "line": "<ASCII line without \\n>"}``; a line that is not printable
  ASCII is stored as ``"hex": "<hex bytes>"`` instead of ``"line"``.

:class:`Recorder` writes it (a transport tap), :func:`load` reads it.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from drivers.errors import ProtocolError

FORMAT = "rigd-trigger-log"
VERSION = 1


class Recorder:
    """A transport tap writing every line to a JSONL fixture. Thread-safe; ``close()`` when done."""

    def __init__(self, path: str | Path, *, source: str = "", note: str = ""):
        self.path = Path(path)
        self._f = self.path.open("w", encoding="ascii")
        self._lock = threading.Lock()
        self._t0: int | None = None
        header = {"format": FORMAT, "version": VERSION, "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
                  "source": source, "note": note}
        self._f.write(json.dumps(header) + "\n")

    def __call__(self, direction: str, line: bytes, t_ns: int) -> None:
        with self._lock:
            if self._f.closed:
                return
            if self._t0 is None:
                self._t0 = t_ns
            rec: dict[str, object] = {"t_ns": t_ns - self._t0, "dir": direction}
            if all(0x20 <= b <= 0x7E for b in line):
                rec["line"] = line.decode("ascii")
            else:
                rec["hex"] = line.hex()
            self._f.write(json.dumps(rec) + "\n")

    def close(self) -> None:
        with self._lock:
            self._f.close()


@dataclass(frozen=True)
class Rec:
    t_ns: int
    dir: str
    line: bytes


def load(path: str | Path) -> tuple[dict, list[Rec]]:
    """Read a fixture; a bad record raises ProtocolError naming the file line."""
    path = Path(path)
    recs: list[Rec] = []
    with path.open("rb") as f:
        lines = f.read().splitlines()
    if not lines:
        raise ProtocolError(f"{path}: empty fixture")
    try:
        header = json.loads(lines[0])
    except ValueError:
        raise ProtocolError(f"{path}:1: header is not JSON", offset=0) from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise ProtocolError(f"{path}:1: not a {FORMAT} file")
    for n, raw in enumerate(lines[1:], start=2):
        try:
            obj = json.loads(raw)
            data = obj["line"].encode("ascii") if "line" in obj else bytes.fromhex(obj["hex"])
            recs.append(Rec(int(obj["t_ns"]), str(obj["dir"]), data))
        except (ValueError, KeyError, TypeError, AttributeError, UnicodeEncodeError) as exc:
            raise ProtocolError(f"{path}:{n}: bad record ({exc})") from None
        if recs[-1].dir not in ("h2d", "d2h"):
            raise ProtocolError(f"{path}:{n}: dir must be h2d or d2h")
    return header, recs
