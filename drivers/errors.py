"""Typed device errors shared by every driver.

The daemon catches :class:`DeviceError` per device, records an event and marks
the frame missing; nothing else is expected to escape a driver's I/O path.
"""

from __future__ import annotations


class DeviceError(Exception):
    """Base of every error a driver raises on purpose."""

    def __init__(self, message: str, *, device: str = ""):
        super().__init__(f"{device}: {message}" if device else message)
        self.device = device


class DeviceTimeout(DeviceError):
    """The device did not answer within the timeout."""


class DeviceDisconnected(DeviceError):
    """The link went away (socket closed, serial port vanished, USB unplugged)."""


class DeviceRefused(DeviceError):
    """The device answered with an error code / refusal for a command."""

    def __init__(self, message: str, *, code: int | str | None = None, device: str = ""):
        super().__init__(message, device=device)
        self.code = code


class ProtocolError(DeviceError):
    """Bytes that do not parse. ``offset`` is the byte offset of the problem within ``data``."""

    def __init__(self, message: str, *, offset: int | None = None, data: bytes | None = None, device: str = ""):
        where = f" at byte {offset}" if offset is not None else ""
        super().__init__(f"{message}{where}", device=device)
        self.offset = offset
        self.data = data


class DeviceNotFound(DeviceError):
    """No device matched (USB VID:PID/serial, serial port path, host unreachable)."""
