"""The daemon's state machine: idle -> scanning <-> paused -> stopping -> idle, plus fault.

Transitions are validated in one place; an illegal one raises :class:`IllegalTransition`
with a message meant for the operator (the client prints it and exits non-zero).
"""

from __future__ import annotations

import enum
import threading
import time
from collections.abc import Callable


class State(str, enum.Enum):
    IDLE = "idle"
    STARTING = "starting"  # devices being (re)checked and the session opened
    SCANNING = "scanning"
    PAUSED = "paused"
    STOPPING = "stopping"
    FAULT = "fault"


ALLOWED: dict[State, frozenset[State]] = {
    State.IDLE: frozenset({State.STARTING}),
    State.STARTING: frozenset({State.SCANNING, State.FAULT, State.IDLE}),
    State.SCANNING: frozenset({State.PAUSED, State.STOPPING, State.FAULT}),
    State.PAUSED: frozenset({State.SCANNING, State.STOPPING, State.FAULT}),
    State.STOPPING: frozenset({State.IDLE, State.FAULT}),
    State.FAULT: frozenset({State.STARTING, State.IDLE}),
}

# What the operator is told when a command does not fit the current state.
_REFUSALS = {
    ("scan.start", State.STARTING): "a scan is already starting",
    ("scan.start", State.SCANNING): "a scan is already running{row}; run `rigd scan stop` first",
    ("scan.start", State.PAUSED): "a scan is paused{row}; `rigd scan resume` or `rigd scan stop` it first",
    ("scan.start", State.STOPPING): "the previous scan is still stopping; try again in a moment",
    ("scan.stop", State.IDLE): "no scan is running",
    ("scan.stop", State.STARTING): "the scan is still starting; try again in a moment",
    ("scan.stop", State.STOPPING): "the scan is already stopping",
    ("scan.stop", State.FAULT): "no scan is running (the daemon is in fault: {reason})",
    ("scan.pause", State.PAUSED): "the scan is already paused",
    ("scan.resume", State.SCANNING): "the scan is not paused",
}


class IllegalTransition(Exception):
    def __init__(self, message: str):
        super().__init__(message)
        self.message = message


class StateMachine:
    """Thread-safe current state plus the reason for the last fault or stop."""

    def __init__(self, on_change: Callable[[State, State, str], None] | None = None):
        self._state = State.IDLE
        self._reason = ""
        self._since = time.monotonic()
        self._cond = threading.Condition()
        self._on_change = on_change

    @property
    def state(self) -> State:
        with self._cond:
            return self._state

    @property
    def reason(self) -> str:
        with self._cond:
            return self._reason

    def snapshot(self) -> tuple[State, str, float]:
        with self._cond:
            return self._state, self._reason, time.monotonic() - self._since

    def to(self, new: State, reason: str = "", *, expect: set[State] | None = None) -> State:
        """Move to ``new``; ``expect`` restricts the states it may come from. Returns the old state."""
        with self._cond:
            old = self._state
            if expect is not None and old not in expect:
                raise IllegalTransition(f"cannot go to {new.value} from {old.value}")
            if new not in ALLOWED[old]:
                raise IllegalTransition(f"cannot go to {new.value} from {old.value}")
            self._state, self._since = new, time.monotonic()
            if reason or new in (State.STARTING, State.SCANNING):
                self._reason = reason
            self._cond.notify_all()
        if self._on_change:
            self._on_change(old, new, reason)
        return old

    def check(self, cmd: str, row: str = "") -> None:
        """Raise :class:`IllegalTransition` with an operator message if ``cmd`` is not allowed now."""
        target = {"scan.start": State.STARTING, "scan.stop": State.STOPPING,
                  "scan.pause": State.PAUSED, "scan.resume": State.SCANNING}[cmd]
        with self._cond:
            st, reason = self._state, self._reason
        if target in ALLOWED[st]:
            return
        tmpl = _REFUSALS.get((cmd, st), f"cannot {cmd.split('.')[1]} while {st.value}")
        raise IllegalTransition(tmpl.format(row=f" (row {row})" if row else "", reason=reason or "unknown"))

    def wait_for(self, states: set[State], timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        with self._cond:
            while self._state not in states:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True
