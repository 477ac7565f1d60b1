"""The docs' links resolve (issue 24): every relative Markdown link in README.md,
CHANGELOG.md and docs/, and every repository path written in backticks there
(``docs/…``, ``benchmarks/…``, ``src/…``, ``tests/…``), names a file or folder that
exists. A moved or renamed file fails here, not in a reader's browser."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")
PATH = re.compile(r"`((?:docs|benchmarks|src|tests)/[^`\s]+)`")


def _missing(page: Path) -> list[str]:
    text = page.read_text()
    missing = []
    for match in LINK.finditer(text):
        target = match.group(1).split("#")[0]
        if target and not re.match(r"[a-z]+:", target) and not (page.parent / target).exists():
            missing.append(f"link {target}")
    for match in PATH.finditer(text):
        path = match.group(1).rstrip(".,;:")
        if not any(c in path for c in "*{}<>…") and not (ROOT / path).exists():
            missing.append(f"path {path}")
    return missing


def test_every_link_and_repository_path_in_the_docs_exists() -> None:
    broken = [f"{page.relative_to(ROOT)}: {m}" for page in PAGES for m in _missing(page)]
    assert not broken, "\n".join(broken)


def test_the_check_sees_a_broken_link(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text("[a](missing.md) and `docs/no_such_file.md`, [b](https://x.org)\n")
    assert _missing(page) == ["link missing.md", "path docs/no_such_file.md"]
