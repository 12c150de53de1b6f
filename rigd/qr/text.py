"""Turn a QR payload's raw bytes into text.

zbar is asked for the raw bytes (its own character-set guess mangles Shift_JIS
into the wrong kanji), and the guess is made here: valid UTF-8 first (ASCII is
a subset, so plant labels always land here), then Shift_JIS (the QR default
for Kanji/Kana in JIS X 0510 practice), then ISO-8859-1, which cannot fail.
"""

from __future__ import annotations


def bytes_to_text(data: bytes) -> str:
    for encoding in ("utf-8", "shift_jis"):
        try:
            return data.decode(encoding)
        except UnicodeDecodeError:
            continue
    return data.decode("latin-1")
