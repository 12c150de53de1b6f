"""Guided board capture: place the board at each Z, two shots s apart, a live check, redo on demand.

The steps run over a small :class:`BoardCaptureSource` so the same workflow
drives the simulator (``rigd.sim.board.SimBoardSource``) and the real rigs
(:class:`LiveBoardSource` over the drivers). Questions go through ``ask`` so
they can be scripted (``--yes``) or read from stdin.
"""

from __future__ import annotations

from typing import Callable, Protocol

import numpy as np

from calibration.captures import CaptureWriter
from calibration.detect import SquareClassifier
from calibration.errors import CalibrationError
from calibration.solve import observe

Shot = tuple[np.ndarray, np.ndarray, np.ndarray]  # colour RGB, ToF distance m, ToF amplitude


class BoardCaptureSource(Protocol):
    def capture(self, rig: str, z_cm: float, shot: int) -> Shot: ...


class LiveBoardSource:
    """Grabs one colour + ToF frame per shot from the rig's drivers.

    ``rigs`` maps a rig name to its opened (colour camera, ToF camera), both with the driver API of
    docs/ARCHITECTURE.md. With a trigger ``controller`` one ``fire()`` triggers both cameras and the
    flash (hardware trigger); without one each camera gets a software ``trigger()``.
    """

    def __init__(self, rigs: dict, controller=None, timeout_s: float = 2.0, baseline_cm: float = 5.0,
                 ticks_per_mm: float | None = None):
        self.rigs = rigs
        self.controller = controller
        self.timeout_s = timeout_s
        self.baseline_cm = baseline_cm
        self.ticks_per_mm = ticks_per_mm
        self.travel_problem: str | None = None  # set after shot 1 when the encoder disagrees with s
        self._ticks0 = 0

    def _check_travel(self, shot: int) -> None:
        if self.controller is None or not self.ticks_per_mm:
            return
        ticks = self.controller.position()
        if shot == 0:
            self._ticks0, self.travel_problem = ticks, None
            return
        moved_cm = (ticks - self._ticks0) / self.ticks_per_mm / 10.0
        if abs(moved_cm - self.baseline_cm) > 0.1 * self.baseline_cm:
            self.travel_problem = (f"the trolley moved {moved_cm:.1f} cm between the shots, "
                                   f"expected {self.baseline_cm:g} cm")

    def capture(self, rig: str, z_cm: float, shot: int) -> Shot:
        colour_dev, tof_dev = self.rigs[rig]
        self._check_travel(shot)
        if self.controller is not None:
            self.controller.fire()
        else:
            for dev in (colour_dev, tof_dev):
                if hasattr(dev, "trigger"):
                    dev.trigger()
        c = colour_dev.grab(timeout_s=self.timeout_s)
        t = tof_dev.grab(timeout_s=self.timeout_s)
        return np.asarray(c.image), np.asarray(t.distance, np.float32), np.asarray(t.amplitude, np.float32)


def check_position(rig: str, z_cm: float, shots: list[Shot], writer: CaptureWriter,
                   clf: SquareClassifier) -> tuple[str | None, str]:
    """Run detection on a fresh position: (what is wrong or None, what was found)."""
    man = writer.manifest
    try:
        obs = observe("live check", rig, z_cm, shots, man.board, man.baseline_cm, clf)
    except CalibrationError as exc:
        return exc.message, ""
    found = f"{len(obs.colour)} colour square pairs, {len(obs.tof)} ToF tile pairs"
    if not obs.tof:
        return f"the ToF camera found no front tile in both shots at Z={z_cm:g} cm", found
    return None, found


def run_capture(source: BoardCaptureSource, rigs: list[str], zs: list[float], writer: CaptureWriter,
                clf: SquareClassifier, ask: Callable[[str], str], say: Callable[[str], None],
                auto: bool = False, max_tries: int = 3, progress: Callable[[], None] | None = None) -> None:
    """Capture every rig at every Z. ``ask`` returns the technician's answer ('' = default / yes).

    A position whose live check fails is redone, at most ``max_tries`` times; the technician may
    also redo a good one (that does not count as a failure).
    """
    s = writer.manifest.baseline_cm
    for rig in rigs:
        for z in zs:
            failures = 0
            while True:
                if ask(f"[{rig}] place the board's front layer at Z = {z:g} cm, square to the rig; "
                       f"Enter when ready, q to quit: ").strip().lower() == "q":
                    raise CalibrationError(f"capture stopped by the operator at {rig} Z={z:g} cm",
                                           hint=f"positions so far are kept in {writer.path}")
                shot0 = source.capture(rig, z, 0)
                ask(f"[{rig}] now move the trolley {s:g} cm forward (board stays still); Enter when done: ")
                shot1 = source.capture(rig, z, 1)
                problem = getattr(source, "travel_problem", None)
                found = ""
                if problem is None:
                    problem, found = check_position(rig, z, [shot0, shot1], writer, clf)
                if problem is None:
                    say(f"[{rig}] Z={z:g} cm: found {found}")
                    answer = "" if auto else ask(f"[{rig}] keep this position? [Y/r(edo)] ").strip().lower()
                    if answer in ("", "y", "yes"):
                        writer.add_position(rig, z, [shot0, shot1])
                        break
                    continue
                failures += 1
                say(f"[{rig}] Z={z:g} cm: {problem} -- redo this position (try {failures}/{max_tries})")
                if failures >= max_tries:
                    raise CalibrationError(f"{rig} Z={z:g} cm: no usable capture after {max_tries} tries",
                                           hint=f"positions so far are kept in {writer.path}")
            if progress:
                progress()
