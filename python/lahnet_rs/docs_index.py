"""The documentation that ships inside the package (``lahnet docs NAME``), so an installed
wheel carries the same pages as the source tree and the README never links to a path that
an index page or a wheel install cannot resolve."""

from __future__ import annotations

from pathlib import Path

DOCS = Path(__file__).resolve().parent / "docs"
MODEL_CARD = Path(__file__).resolve().parent / "weights" / "MODEL_CARD.md"


def pages() -> dict[str, Path]:
    """Page name (lower-case file stem, ``model-card`` for the weights' card) -> file."""
    found = {p.stem.lower(): p for p in sorted(DOCS.glob("*.md"))}
    if MODEL_CARD.is_file():
        found["model-card"] = MODEL_CARD
    return found


def page(name: str) -> Path:
    """The file of a page; ``ValueError`` naming the pages there are for an unknown name."""
    known = pages()
    key = Path(str(name)).stem.lower()
    if key not in known:
        raise ValueError(f"no documentation page {name!r}; pages: {', '.join(sorted(known))}")
    return known[key]


def summary(path: Path) -> str:
    """A page's title: its first Markdown heading."""
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            return line.lstrip("#").strip()
    return ""
