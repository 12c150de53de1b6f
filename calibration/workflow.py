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

    def __init__(self, rigs: dict, controller=None, timeout_s: float = 2.0):
        self.rigs = rigs
        self.controller = controller
        self.timeout_s = timeout_s

    def capture(self, rig: str, z_cm: float, shot: int) -> Shot:
        colour_dev, tof_dev = self.rigs[rig]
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
                   clf: SquareClassifier) -> str | None:
    """Run detection on a fresh position; None if fine, else what is wrong (for the technician)."""
    man = writer.manifest
    try:
        obs = observe("live check", rig, z_cm, shots, man.board, man.baseline_cm, clf)
    except CalibrationError as exc:
        return exc.message
    if not obs.tof:
        return f"the ToF camera found no front tile in both shots at Z={z_cm:g} cm"
    return None


def run_capture(source: BoardCaptureSource, rigs: list[str], zs: list[float], writer: CaptureWriter,
                clf: SquareClassifier, ask: Callable[[str], str], say: Callable[[str], None],
                auto: bool = False, max_tries: int = 3, progress: Callable[[], None] | None = None) -> None:
    """Capture every rig at every Z. ``ask`` returns the technician's answer ('' = default / yes)."""
    s = writer.manifest.baseline_cm
    for rig in rigs:
        for z in zs:
            for attempt in range(1, max_tries + 1):
                if ask(f"[{rig}] place the board's front layer at Z = {z:g} cm, square to the rig; "
                       f"Enter when ready, q to quit: ").strip().lower() == "q":
                    raise CalibrationError(f"capture stopped by the operator at {rig} Z={z:g} cm",
                                           hint=f"positions so far are kept in {writer.path}")
                shot0 = source.capture(rig, z, 0)
                ask(f"[{rig}] now move the trolley {s:g} cm forward (board stays still); Enter when done: ")
                shot1 = source.capture(rig, z, 1)
                problem = check_position(rig, z, [shot0, shot1], writer, clf)
                if problem is None:
                    say(f"[{rig}] Z={z:g} cm: squares found in both shots")
                    answer = "" if auto else ask("keep this position? [Y/r(edo)] ").strip().lower()
                    if answer in ("", "y", "yes"):
                        writer.add_position(rig, z, [shot0, shot1])
                        break
                else:
                    say(f"[{rig}] Z={z:g} cm: {problem} -- redo this position (try {attempt}/{max_tries})")
            else:
                raise CalibrationError(f"{rig} Z={z:g} cm: no usable capture after {max_tries} tries",
                                       hint=f"positions so far are kept in {writer.path}")
            if progress:
                progress()
