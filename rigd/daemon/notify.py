"""sd_notify(3) without libsystemd: one datagram to ``$NOTIFY_SOCKET``.

``NOTIFY_SOCKET`` is a filesystem path or, starting with ``@``, an abstract
socket name. Outside systemd (variable unset) every call is a no-op.
"""

from __future__ import annotations

import os
import socket


class Notifier:
    def __init__(self, address: str | None = None, env: dict[str, str] | None = None):
        env = os.environ if env is None else env
        self.address = address if address is not None else env.get("NOTIFY_SOCKET", "")
        self._watchdog_usec = _watchdog_usec(env)
        self._sock: socket.socket | None = None

    @property
    def enabled(self) -> bool:
        return bool(self.address)

    def watchdog_interval_s(self) -> float | None:
        """Half of WATCHDOG_USEC (how often to ping), or None when no watchdog is asked for."""
        return self._watchdog_usec / 2e6 if self._watchdog_usec else None

    def send(self, *fields: str) -> bool:
        if not self.address:
            return False
        addr = self.address
        if addr.startswith("@"):
            addr = "\0" + addr[1:]
        try:
            if self._sock is None:
                # Non-blocking: a datagram to a receiver whose queue is full would otherwise block us.
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)
            self._sock.sendto("\n".join(fields).encode(), addr)
            return True
        except OSError:
            return False  # systemd gone, not listening or not reading: never fatal

    def ready(self, status: str = "") -> bool:
        return self.send("READY=1", *( [f"STATUS={status}"] if status else []))

    def status(self, text: str) -> bool:
        return self.send(f"STATUS={text.replace(chr(10), ' ')}")

    def watchdog(self) -> bool:
        return self.send("WATCHDOG=1")

    def stopping(self, status: str = "") -> bool:
        return self.send("STOPPING=1", *( [f"STATUS={status}"] if status else []))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _watchdog_usec(env) -> int:
    try:
        usec = int(env.get("WATCHDOG_USEC", "0"))
    except ValueError:
        return 0
    pid = env.get("WATCHDOG_PID")
    if pid and pid.isdigit() and int(pid) != os.getpid():
        return 0  # meant for another process
    return max(0, usec)
