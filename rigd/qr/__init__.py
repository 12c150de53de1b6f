"""QR plant-label decoding: ``decode(image, roi=None) -> list[Code]``.

See ``docs/qr.md`` for the pipeline, the budget and the figures. The daemon reaches this package
only through its label path, :mod:`rigd.daemon.labels` (reading -> plant tracker -> plant rows).
"""

from rigd.qr.decode import (
    DEFAULT_BUDGET_MS,
    Code,
    DecodeReport,
    decode,
    decode_plain,
    decode_report,
    order_corners,
    pot_band,
)


__all__ = [
    "DEFAULT_BUDGET_MS",
    "Code",
    "DecodeReport",
    "decode",
    "decode_plain",
    "decode_report",
    "order_corners",
    "pot_band",
]
