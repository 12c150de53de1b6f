"""QR plant-label decoding: ``decode(image, roi=None) -> list[Code]``.

See ``docs/qr.md`` for the pipeline, the budget and the figures.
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



def trigger_labels(trigger: int, report: DecodeReport, rig: str = "rig0"):
    """The :class:`rigd.plants.TriggerLabels` the plant tracker wants, from one frame's report."""
    from rigd.plants import SeenCode, TriggerLabels

    return TriggerLabels(trigger, [SeenCode(c.text, rig, c.quality) for c in report.codes],
                         report.detected_but_unread)


__all__ = [
    "trigger_labels",
    "DEFAULT_BUDGET_MS",
    "Code",
    "DecodeReport",
    "decode",
    "decode_plain",
    "decode_report",
    "order_corners",
    "pot_band",
]
