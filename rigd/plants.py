"""Trigger -> plant assignment from the QR labels seen during a scan (pure: no I/O, no threads needed).

Rules (see docs/qr.md):

* Each trigger belongs to the plant whose label was seen last. When a trigger
  sees several labels (the previous pot's label is still in view while the
  next one enters), the label first seen most recently wins. The assignment
  only moves forward (the trolley scans one way): an older label seen again
  alone does not take triggers back, so plant rows never overlap.
* Triggers before the first label: with ``leading="first"`` (default) they
  are back-filled into the first plant (a row starts at its first pot); with
  ``leading="none"`` they belong to no plant.
* A label the detector found but nobody could decode (``detected_but_unread``)
  on ``min_unread`` consecutive triggers with no decoded label starts an
  ``unknown-N`` plant from the first of those triggers and emits a warning
  event. A single unreadable frame is normal (label entering/leaving the
  view) and changes nothing. If the label of the plant before the unknown
  one is read again before any new label, the unknown was that label,
  briefly unreadable: its triggers go back and its slot becomes a blank row.
* Triggers may arrive out of order (decoding runs in a worker pool); they
  are applied in index order, and :meth:`PlantTracker.flush` applies what is
  left (gaps are skipped) at the end of the scan.

The daemon feeds one :class:`TriggerLabels` per trigger from its decode
worker, writes :meth:`PlantTracker.take_changed` rows into the session's
``/plants`` slots and logs the returned events.
"""

from __future__ import annotations

import re
import threading
from dataclasses import dataclass, field, replace
from typing import Iterable, Literal, Sequence

from rigd.session.layout import PLANT_ID_LEN

Event = tuple[str, str, str]  # (level, source, message), for the session's /events
UNKNOWN_PREFIX = "unknown-"

# The plant-label format: a plant id is the text of its pot's QR label. One rule for the labels
# the QR path accepts and the ids typed at `rigd session label`: letters, digits and . _ - : / +,
# starting with a letter or digit, at most PLANT_ID_MAX bytes (a /plants slot of the session).
PLANT_ID_MAX = PLANT_ID_LEN
_PLANT_ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._:/+-]*")


def plant_id_problem(text: str) -> str | None:
    """None for a valid plant id, else what is wrong with it."""
    if not text:
        return "empty plant id"
    if len(text.encode("utf-8")) > PLANT_ID_MAX:
        return f"plant id is {len(text.encode('utf-8'))} bytes, at most {PLANT_ID_MAX}"
    if not _PLANT_ID_RE.fullmatch(text):
        return (f"plant id {text!r} is not a plant label: use letters, digits and . _ - : / + "
                f"(starting with a letter or digit), e.g. SPICY-G017-P03")
    return None


@dataclass(frozen=True)
class SeenCode:
    text: str
    rig: str = "rig0"
    quality: float = 1.0


@dataclass(frozen=True)
class TriggerLabels:
    """What the decode worker saw at one trigger (all rigs merged)."""

    trigger: int
    codes: Sequence[SeenCode] = ()
    detected_but_unread: bool = False


@dataclass(frozen=True)
class PlantRow:
    plant_id: str
    rig: str  # name of the rig that first read the label ("" for an unknown plant)
    first_trigger: int  # -1 = owns no trigger (its label was only read next to a newer one)
    last_trigger: int
    decode_count: int  # triggers on which this label was decoded
    quality: float  # mean decode quality over those triggers, 0 when never decoded

    def contains(self, trigger: int) -> bool:
        return self.first_trigger <= trigger <= self.last_trigger


BLANK_ROW = PlantRow("", "", -1, -1, 0, 0.0)


@dataclass
class _Plant:
    plant_id: str
    rig: str
    first_trigger: int
    last_trigger: int
    first_seen: int  # trigger of the first sighting (orders labels seen together)
    decode_count: int = 0
    quality_sum: float = 0.0

    def row(self) -> PlantRow:
        q = self.quality_sum / self.decode_count if self.decode_count else 0.0
        return PlantRow(self.plant_id, self.rig, self.first_trigger, self.last_trigger, self.decode_count,
                        round(q, 4))


@dataclass
class PlantTracker:
    min_unread: int = 2
    leading: Literal["first", "none"] = "first"
    source: str = "qr"
    start: int = 0  # index of the scan's first trigger
    max_pending: int = 256  # a trigger never observed holds the rest back at most this long
    _plants: list[_Plant] = field(default_factory=list)  # in slot order
    _by_text: dict[str, int] = field(default_factory=dict)
    _current: int | None = None
    _assign: dict[int, int] = field(default_factory=dict)  # trigger -> slot
    _leading: list[int] = field(default_factory=list)
    _unread_run: list[int] = field(default_factory=list)
    _n_unknown: int = 0
    _pending: dict[int, TriggerLabels] = field(default_factory=dict)
    _next: int | None = None
    _changed: set[int] = field(default_factory=set)
    _unknown_prev: dict[int, int | None] = field(default_factory=dict)  # unknown slot -> plant before it
    _dropped: set[int] = field(default_factory=set)  # merged-back unknown slots (written as blank rows)
    _foreign: set[str] = field(default_factory=set)  # QR texts that are not plant labels (warned once)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    # -- feeding -------------------------------------------------------------
    def observe(self, labels: TriggerLabels) -> list[Event]:
        """Record one trigger's labels; returns the events to log. Thread-safe."""
        with self._lock:
            if self._next is None:
                self._next = self.start
            if labels.trigger < self._next or labels.trigger in self._pending:
                return [("warning", self.source, f"trigger {labels.trigger} observed twice or too late; ignored")]
            self._pending[labels.trigger] = labels
            events: list[Event] = []
            if len(self._pending) > self.max_pending:
                missing = self._next
                self._next = min(self._pending)
                events.append(("warning", self.source,
                               f"no labels ever reported for triggers {missing}..{self._next - 1}; skipped"))
            while self._next in self._pending:
                events += self._apply(self._pending.pop(self._next))
                self._next += 1
            return events

    def flush(self) -> list[Event]:
        """Apply triggers still waiting behind a gap (end of scan). Thread-safe."""
        with self._lock:
            events: list[Event] = []
            for t in sorted(self._pending):
                events += self._apply(self._pending.pop(t))
                self._next = t + 1
            return events

    # -- reading -------------------------------------------------------------
    def rows(self) -> list[PlantRow]:
        with self._lock:
            return [p.row() for i, p in enumerate(self._plants) if i not in self._dropped]

    def take_changed(self) -> list[tuple[int, PlantRow]]:
        """(slot, row) for every plant row changed since the last call, for ``SessionWriter.set_plant``.

        A merged-back unknown plant comes as :data:`BLANK_ROW` (empty id = unused slot in ``/plants``)."""
        with self._lock:
            out = [(s, BLANK_ROW if s in self._dropped else self._plants[s].row()) for s in sorted(self._changed)]
            self._changed.clear()
            return out

    def plant_of(self, trigger: int) -> str | None:
        with self._lock:
            slot = self._assign.get(trigger)
            return None if slot is None else self._plants[slot].plant_id

    # -- rules ---------------------------------------------------------------
    def _apply(self, lab: TriggerLabels) -> list[Event]:
        t = lab.trigger
        events: list[Event] = []
        seen: dict[str, SeenCode] = {}
        for c in lab.codes:
            if plant_id_problem(c.text):  # some other QR code in view (a sticker, a poster)
                if c.text not in self._foreign:
                    self._foreign.add(c.text)
                    events.append(("warning", self.source,
                                   f"trigger {t}: ignored a QR code that is not a plant label: {c.text[:40]!r}"))
                continue
            seen.setdefault(c.text, c)
        if seen:
            self._unread_run.clear()
            for text, code in seen.items():
                if text not in self._by_text:
                    self._new_plant(text, code.rig, t, t)
                    events.append(("info", self.source, f"plant {text} from trigger {t} ({code.rig})"))
                p = self._plants[self._by_text[text]]
                p.decode_count += 1
                p.quality_sum += code.quality
                self._changed.add(self._by_text[text])
            # "Newer" = first seen later; among labels first seen on the same trigger, the later slot.
            age = lambda slot: (self._plants[slot].first_seen, slot)  # noqa: E731
            newest = max((self._by_text[s] for s in seen), key=age)
            cur = self._current
            if cur is None or age(newest) >= age(cur):
                self._switch_to(newest, t)
            elif self._unknown_prev.get(cur) == newest:
                events.append(self._revert_unknown(cur, newest))
                self._switch_to(newest, t)
            else:
                # An older label seen again (the new pot's label hidden for a frame): the
                # assignment only moves forward, the trolley scans in one direction.
                self._move(t, cur)
            return events
        if lab.detected_but_unread:
            self._unread_run.append(t)
            if len(self._unread_run) >= self.min_unread and not self._current_is_unknown_since(self._unread_run[0]):
                start = self._unread_run[0]
                self._n_unknown += 1
                pid = f"{UNKNOWN_PREFIX}{self._n_unknown}"
                slot = self._new_plant(pid, "", start, start)
                self._unknown_prev[slot] = self._current
                if self._current is None and self.leading == "first":
                    self._unread_run[:0] = self._leading
                    self._leading.clear()
                for u in self._unread_run:
                    self._move(u, slot)
                self._current = slot
                events.append(("warning", self.source,
                               f"unreadable plant label at triggers {start}..{t}: recorded as {pid}; "
                               f"fix with `rigd session label FILE --trigger {start} --plant ID`"))
                return events
        else:
            self._unread_run.clear()
        if self._current is None:
            self._leading.append(t)
        else:
            self._move(t, self._current)
        return events

    def _revert_unknown(self, unknown: int, plant: int) -> Event:
        """The previous plant's label is readable again: the unknown was that label, unreadable for a while."""
        u = self._plants[unknown]
        span = f"{u.first_trigger}..{u.last_trigger}"
        for trig in [x for x, s in self._assign.items() if s == unknown]:
            self._move(trig, plant)
        self._dropped.add(unknown)
        self._changed.add(unknown)
        del self._unknown_prev[unknown]
        return ("info", self.source, f"{u.plant_id} (triggers {span}) was {self._plants[plant].plant_id} "
                                     f"after all: merged back")

    def _current_is_unknown_since(self, start: int) -> bool:
        if self._current is None:
            return False
        p = self._plants[self._current]
        return p.plant_id.startswith(UNKNOWN_PREFIX) and p.first_trigger <= start

    def _new_plant(self, pid: str, rig: str, first: int, first_seen: int) -> int:
        # Owns no trigger until _move gives it one (first = last = -1 until then).
        slot = len(self._plants)
        self._plants.append(_Plant(pid, rig, -1, -1, first_seen))
        if not pid.startswith(UNKNOWN_PREFIX):
            self._by_text[pid] = slot
        self._changed.add(slot)
        return slot

    def _switch_to(self, slot: int, t: int) -> None:
        if self._current is None and self.leading == "first" and self._leading:
            for lt in self._leading:
                self._move(lt, slot)
            self._leading.clear()
        self._current = slot
        self._move(t, slot)

    def _move(self, t: int, slot: int) -> None:
        old = self._assign.get(t)
        self._assign[t] = slot
        p = self._plants[slot]
        p.first_trigger = t if p.first_trigger < 0 else min(p.first_trigger, t)
        p.last_trigger = max(p.last_trigger, t)
        self._changed.add(slot)
        if old is not None and old != slot:  # only when an unread run turns into an unknown plant
            mine = [u for u, s in self._assign.items() if s == old]
            q = self._plants[old]
            q.first_trigger, q.last_trigger = min(mine, default=-1), max(mine, default=-1)
            self._changed.add(old)


def relabel(rows: Iterable[PlantRow], trigger: int, plant_id: str, split: bool = False
            ) -> tuple[list[PlantRow], str]:
    """Give the plant row containing ``trigger`` the id ``plant_id``; returns (new rows, what changed).

    With ``split``, only triggers from ``trigger`` to the end of that row change
    (the earlier part keeps its id): for two plants the tracker merged because a
    label was missed entirely. Neighbouring rows that end up with the same id are
    merged into one. Raises ``ValueError`` (trigger in no row, empty id).
    """
    plant_id = plant_id.strip()
    if not plant_id:
        raise ValueError("plant id is empty")
    rows = sorted(rows, key=lambda r: (r.first_trigger, r.last_trigger))
    hits = [i for i, r in enumerate(rows) if r.contains(trigger)]
    if not hits:
        spans = ", ".join(f"{r.plant_id} {r.first_trigger}..{r.last_trigger}" for r in rows) or "none"
        raise ValueError(f"trigger {trigger} belongs to no plant row (rows: {spans})")
    i = hits[-1]
    old = rows[i]
    if split and trigger > old.first_trigger:
        head = replace(old, last_trigger=trigger - 1)
        tail = PlantRow(plant_id, old.rig, trigger, old.last_trigger, 0, 0.0)
        rows[i : i + 1] = [head, tail]
        what = f"split {old.plant_id} at trigger {trigger}: {trigger}..{old.last_trigger} is now {plant_id}"
    else:
        rows[i] = replace(old, plant_id=plant_id)
        what = f"{old.plant_id} (triggers {old.first_trigger}..{old.last_trigger}) is now {plant_id}"
    # A row of that id that owns no trigger (its label was only read next to a newer one) joins in.
    idle = [r for r in rows if r.plant_id == plant_id and r.first_trigger < 0]
    if idle:
        rows = [r for r in rows if not (r.plant_id == plant_id and r.first_trigger < 0)]
        k = next(j for j, r in enumerate(rows) if r.plant_id == plant_id and r.contains(trigger))
        target = rows[k]
        for r in idle:
            n = target.decode_count + r.decode_count
            q = (target.quality * target.decode_count + r.quality * r.decode_count) / n if n else 0.0
            target = replace(target, decode_count=n, quality=round(q, 4), rig=target.rig or r.rig)
        rows[k] = target
    return _merge_neighbours(rows), what


def _merge_neighbours(rows: list[PlantRow]) -> list[PlantRow]:
    out: list[PlantRow] = []
    for r in rows:
        prev = out[-1] if out else None
        if prev and prev.plant_id == r.plant_id and r.first_trigger <= prev.last_trigger + 1:
            n = prev.decode_count + r.decode_count
            q = (prev.quality * prev.decode_count + r.quality * r.decode_count) / n if n else 0.0
            rig = prev.rig or r.rig
            out[-1] = PlantRow(r.plant_id, rig, prev.first_trigger, max(prev.last_trigger, r.last_trigger), n,
                               round(q, 4))
        else:
            out.append(r)
    return out
