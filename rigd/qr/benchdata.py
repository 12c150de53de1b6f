"""Reader for the third-party QR benchmark folders (``benchdata/qr``: zxing and zxing-cpp blackbox sets).

Layout (see that folder's SOURCE.md): each set folder holds ``STEM.png|jpg|webp``
with the expected text in ``STEM.txt`` (UTF-8, line breaks are part of the
payload). ``*.metadata.txt`` / ``*.result.txt`` are not expectations, and
images without a ``.txt`` (structured-append parts) are not cases.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp")


@dataclass(frozen=True)
class Case:
    set_name: str
    image: Path
    expected: str


def find_root(repo_root: Path) -> Path | None:
    """``<repo>/../shared/benchdata/qr`` if it exists (where CI and the dev machines keep it)."""
    p = Path(repo_root).resolve().parent / "shared" / "benchdata" / "qr"
    return p if p.is_dir() else None


def load_cases(root: Path, sets: list[str] | None = None) -> list[Case]:
    cases = []
    for folder in sorted(p for p in Path(root).iterdir() if p.is_dir() and p.name != "LICENSES"):
        if sets and folder.name not in sets:
            continue
        for txt in sorted(folder.glob("*.txt")):
            if txt.name.endswith((".metadata.txt", ".result.txt")):
                continue
            stem = txt.name[: -len(".txt")]
            images = [folder / (stem + s) for s in IMAGE_SUFFIXES if (folder / (stem + s)).is_file()]
            if images:
                cases.append(Case(folder.name, images[0], txt.read_bytes().decode("utf-8")))
    return cases
