"""Trigger/flash controller on USB-serial: line protocol (``PROTOCOL.md``), driver, pty fake, recorder."""

from drivers.trigger.device import TriggerController

__all__ = ["TriggerController"]
