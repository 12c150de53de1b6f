"""What every device class shares: ``with Driver(...) as dev:`` opens it and always closes it."""

from __future__ import annotations

from typing import Self


class DeviceContext:
    """Context-manager behaviour for a device class with ``open()``, ``close()`` and ``is_open``."""

    is_open: bool

    def __enter__(self) -> Self:
        if not self.is_open:
            self.open()  # type: ignore[attr-defined]
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()  # type: ignore[attr-defined]
