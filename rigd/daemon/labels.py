"""The label path of a scan, behind one module: rig0's colour frame -> pot labels -> plant rows.

What a scan sees of it is :class:`LabelPath`: ``frames(index, rig_frames, depth)`` for every
trigger (a frame handler of the capture pipeline; no colour frame = no label seen), ``stop()`` at the end, and
``plants`` / ``status()`` for reporting. Inside, in order:

- the pot band of the frame (``rigd.qr.pot_band``) is decoded off the timing path, in the
  worker process of :class:`rigd.daemon.qrproc.QRDecoder` (or in a thread, ``in_process``);
- the answer is a :class:`Reading`, the one result type of the path (the worker process
  returns it too; :meth:`Reading.of` is the one converter from the decoder's report);
- :meth:`Reading.for_trigger` gives the ``rigd.plants.TriggerLabels`` the
  :class:`~rigd.plants.PlantTracker` takes; every trigger reaches the tracker in order
  (no frame, a skipped frame or a failed decode = no label seen);
- the tracker's events go to ``event(level, source, message)`` and its changed plant rows to
  ``set_plant(slot, plant_id, rig, first, last, decode_count, quality)`` (the session writer).

A bounded queue keeps the path from ever holding up the trigger loop: when decoding falls
behind, frames are skipped and counted.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

log = logging.getLogger("rigd.labels")

EventSink = Callable[[str, str, str], None]


@dataclass(frozen=True)
class Reading:
    """What one frame's pot band says: the codes read, and whether a label was seen but not read."""

    codes: tuple[tuple[str, float], ...] = ()  # (text, quality)
    detected_but_unread: bool = False
    ms: float = 0.0

    @classmethod
    def of(cls, report: Any) -> Reading:
        """From a ``rigd.qr.DecodeReport``."""
        return cls(tuple((c.text, float(c.quality)) for c in report.codes), bool(report.detected_but_unread),
                   float(report.ms))

    def for_trigger(self, index: int, rig: str):
        """The :class:`rigd.plants.TriggerLabels` of trigger ``index`` seen by ``rig``."""
        from rigd.plants import SeenCode, TriggerLabels

        return TriggerLabels(index, tuple(SeenCode(t, rig, q) for t, q in self.codes), self.detected_but_unread)


def read_band(band, budget_ms: float) -> Reading:
    """Decode one pot band (what the worker process runs)."""
    from rigd.qr import decode_report

    return Reading.of(decode_report(band, budget_ms=budget_ms))


class LabelPath:
    """One scan's labels: a decoding thread fed by a bounded queue, the plant tracker, the plant rows."""

    def __init__(self, decoder: Any, rig: str, *, event: EventSink,
                 set_plant: Callable[[int, str, str, int, int, int, float], None], queue_size: int = 2):
        from rigd.plants import PlantTracker

        self.decoder, self.rig, self.event, self.set_plant = decoder, rig, event, set_plant
        self.tracker = PlantTracker()
        self.plants: dict[int, dict[str, Any]] = {}  # slot -> plant row
        self._q: queue.Queue[tuple[int, Any] | None] = queue.Queue(maxsize=queue_size)
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()  # the tracker sees triggers from one thread at a time, in order
        self.skipped = self.done = self.errors = 0

    # -- the pipeline's side -------------------------------------------------------------------
    def frames(self, index: int, frames: dict[str, Any], depth: Any = None) -> None:
        """A :class:`rigd.daemon.pipeline.FrameHandler`: this rig's colour frame goes to :meth:`offer`."""
        rf = frames.get(self.rig)
        self.offer(index, rf.colour if rf is not None else None)

    def offer(self, index: int, image: Any) -> bool:
        """Queue a frame for decoding; None (no frame) or a full queue -> no label seen, at once."""
        if image is not None:
            try:
                self._q.put_nowait((index, image))
                return True
            except queue.Full:
                self.skipped += 1
        self._observe(index, Reading())
        return False

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="rigd-qr", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Let queued frames finish (bounded by the queue size), then close the open plant rows."""
        try:
            self._q.put(None, timeout=timeout_s)
        except queue.Full:
            pass
        if self._thread:
            self._thread.join(timeout_s)
        with self._lock:
            self._apply(self.tracker.flush())

    def status(self) -> dict[str, int]:
        return {"done": self.done, "skipped": self.skipped, "errors": self.errors}

    # -- inside --------------------------------------------------------------------------------
    def _run(self) -> None:
        while True:
            try:
                item = self._q.get(timeout=0.5)
            except queue.Empty:
                continue
            if item is None:
                return
            index, image = item
            try:
                reading = self.decoder.decode(image)
            except Exception:  # noqa: BLE001 - a failed decode is a trigger with no label seen
                self.errors += 1
                log.exception("QR decode of trigger %d failed", index)
                reading = Reading()
            else:
                self.done += 1
            self._observe(index, reading)

    def _observe(self, index: int, reading: Reading) -> None:
        with self._lock:
            self._apply(self.tracker.observe(reading.for_trigger(index, self.rig)))

    def _apply(self, events: list) -> None:
        for ev in events:
            self.event(*ev)
        for slot, row in self.tracker.take_changed():
            # Keyed by slot: an unknown-N plant folded back into its neighbour comes back blank.
            if row.plant_id:
                self.plants[slot] = {"slot": slot, **row.__dict__}
            else:
                self.plants.pop(slot, None)
            try:
                self.set_plant(slot, row.plant_id, row.rig, row.first_trigger, row.last_trigger,
                               row.decode_count, row.quality)
            except Exception as exc:  # noqa: BLE001 - e.g. more plants than the file has slots
                self.event("error", "plants", f"could not record plant {row.plant_id}: {exc}")
