"""The device contract: what the daemon may use of a device, and of a fake that stands in for one.

``Device`` / ``Camera`` / ``Controller`` are ``typing.Protocol``s (runtime-checkable, as
``drivers.clock.Clock`` is) for the API in docs/ARCHITECTURE.md "Device API"; every driver in
drivers/ satisfies them (tests/test_device_contract.py checks it at run time). :func:`reconnect`
is the one reconnect every driver's ``reconnect()`` and the daemon's capture workers use.

A fake (``FakeEndpoint``) is plugged in one way for every device: ``fake.endpoint()`` gives the
keyword arguments of the real driver's constructor that reach it (a TCP port, a pty path, a
``tcp://`` URL, or an in-process ``capture_factory=`` / ``backend=``), so
``Driver(**fake.endpoint())`` is a real driver speaking to that fake.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

from drivers.backoff import Backoff, retry
from drivers.errors import DeviceDisconnected, DeviceError
from drivers.frames import Identity, TriggerEvent

DEFAULT_BACKOFF = dict(initial_s=0.05, max_s=1.0)  # a driver's own reconnect: quick, bounded


@runtime_checkable
class Device(Protocol):
    """Every device: open/close (idempotent, also ``with``), identity, bounded reconnect."""

    name: str

    @property
    def is_open(self) -> bool: ...

    def open(self) -> Any: ...

    def close(self) -> None: ...

    def identity(self) -> Identity: ...

    def configure(self, **settings: Any) -> None: ...

    def reconnect(self, attempts: int | None = None, backoff: Backoff | None = None,
                  stop: threading.Event | None = None) -> int: ...

    def __enter__(self) -> Any: ...

    def __exit__(self, *exc: object) -> None: ...


@runtime_checkable
class Camera(Device, Protocol):
    """A triggered camera (ToF, colour, depth camera): what a capture worker calls per trigger."""

    def arm(self) -> None: ...

    def trigger(self) -> None: ...

    def grab(self, timeout_s: float | None = None) -> Any: ...  # ToFFrame | ColourFrame | DepthFrame


@runtime_checkable
class Controller(Device, Protocol):
    """The trigger controller: encoder, trigger modes, flashes, the trigger events themselves."""

    def set_time_mode(self, interval_us: int) -> None: ...

    def set_distance_mode(self, interval_ticks: int) -> None: ...

    def set_flash(self, channel: int, pulse_us: int) -> None: ...

    def arm(self) -> None: ...

    def disarm(self) -> None: ...

    def fire(self, timeout_s: float | None = None) -> TriggerEvent: ...

    def position(self) -> int: ...

    def next_event(self, timeout_s: float) -> TriggerEvent | None: ...


@runtime_checkable
class FaultReporting(Protocol):
    """A device that collects what went wrong on its line between calls (the trigger controller:
    its ``EVT`` lines, garbled lines, ``ERR -``) and counts it. Optional: a daemon asks
    ``isinstance(dev, FaultReporting)`` before draining it."""

    def take_faults(self) -> list[Any]: ...  # protocol records (with .code/.text) or ProtocolError

    @property
    def counters(self) -> dict[str, int]: ...


@runtime_checkable
class FakeEndpoint(Protocol):
    """A fake device: serve it, point a real driver at it, take it away."""

    def start(self) -> Any: ...

    def stop(self) -> None: ...

    def endpoint(self) -> dict[str, Any]: ...  # the driver constructor's keyword arguments that reach it


class InProcessFake:
    """Base of a fake that plugs into its driver in process (``capture_factory=``, ``backend=``): there is
    nothing to serve, so ``start()`` / ``stop()`` only make it a ``FakeEndpoint`` like the others."""

    def start(self) -> Any:
        return self

    def stop(self) -> None:
        pass


def _quiet_close(dev: Device) -> None:
    try:
        dev.close()
    except Exception:  # noqa: BLE001 - closing a broken device must not raise
        pass


def reconnect(dev: Device, bring_up: Callable[[], None] | None = None, *, attempts: int | None = 5,
              backoff: Backoff | None = None, stop: threading.Event | None = None,
              on_error: Callable[[BaseException], None] | None = None) -> int:
    """Close ``dev``, then ``bring_up()`` (default ``dev.open``) with bounded backoff until it works.

    A failed attempt closes the device again, so each try starts clean. ``attempts=None`` tries
    until it works or ``stop`` is set. Returns the number of attempts it took; raises the last
    :class:`DeviceError` when it gives up (``DeviceDisconnected`` if ``stop`` was set before any try).
    """
    bring_up = bring_up or dev.open
    tries = 0
    _quiet_close(dev)
    if stop is not None and stop.is_set():
        raise DeviceDisconnected("reconnect cancelled", device=getattr(dev, "name", ""))

    def attempt() -> None:
        nonlocal tries
        tries += 1
        try:
            bring_up()
        except DeviceError:
            _quiet_close(dev)
            raise

    retry(attempt, attempts=attempts, backoff=backoff or Backoff(**DEFAULT_BACKOFF), stop=stop, on_error=on_error)
    return tries
