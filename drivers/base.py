"""What every device class shares: ``with Driver(...) as dev:`` opens it and always closes it, and
``reconnect()`` — the one template (``drivers.contract.reconnect``) every driver uses."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Self

from drivers import contract
from drivers.backoff import Backoff


class DeviceContext:
    """Context-manager behaviour and the reconnect template for a device class with ``open()``,
    ``close()`` and ``is_open``. A driver says what a reconnect restores by overriding ``_reopen``."""

    is_open: bool
    reconnect_attempts: int = 5

    def __enter__(self) -> Self:
        if not self.is_open:
            self.open()  # type: ignore[attr-defined]
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()  # type: ignore[attr-defined]

    def _reopen(self) -> Callable[[], None]:
        """Called before the reconnect closes the device; returns what one attempt does (open, then
        restore the settings/arming captured now). Default: just ``open()``."""
        return self.open  # type: ignore[attr-defined]

    def reconnect(self, attempts: int | None = None, backoff: Backoff | None = None,
                  stop: threading.Event | None = None) -> int:
        """Close, then open again with bounded backoff, restoring what the driver restores; the number
        of attempts it took. Raises the last DeviceError when every attempt failed; the next
        reconnect then still restores the state from before the first one."""
        steps = getattr(self, "_unfinished_reopen", None) or self._reopen()
        self._unfinished_reopen = steps
        n = contract.reconnect(self, steps, backoff=backoff, stop=stop,  # type: ignore[arg-type]
                               attempts=self.reconnect_attempts if attempts is None else attempts)
        self._unfinished_reopen = None
        return n
