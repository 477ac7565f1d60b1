"""The README.md of every experiment folder under docs/results/ and the index page.

Each folder's README.md starts with a hand-written page (what was run, what it shows,
how to reproduce it); below the marker line this module writes the list of the
folder's files, with what each result file records about where it came from (code
version, dataset hash, seeds, command). The index, ``docs/results/README.md``, lists
the folders with the first paragraph of their page. ``doctor-rl results`` rewrites
them; ``doctor-rl results --check`` says which are out of date (a test runs it).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from doctor_rl.core.files import write_text_atomic
from doctor_rl.core.records import RecordError
from doctor_rl.experiments.results_manifest import variants_table

MARKER = "<!-- Below: written by `doctor-rl results`; edit the text above this line. -->"
INDEX_TITLE = "# Results"


def records(path: Path) -> Iterator[dict[str, Any]]:
    """The JSON objects a result file holds (one, or one per line of a .jsonl), read as
    strict JSON: a file that is not, or that holds NaN or Infinity (which Python's json
    writes unless told not to, and jq, JavaScript or Go refuse), raises RecordError
    naming the file (and line)."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordError(f"{path}: cannot be read ({type(exc).__name__}: {exc})") from None
    if path.suffix == ".jsonl":
        for number, line in enumerate(text.splitlines(), start=1):
            if line.strip():
                yield _parse(line, f"{path}:{number}")
        return
    payload = _parse(text, str(path))
    if isinstance(payload, dict):
        yield payload


def _refuse(constant: str) -> None:
    raise ValueError(f"{constant} is not JSON")


def _parse(text: str, where: str) -> Any:
    try:
        return json.loads(text, parse_constant=_refuse)
    except ValueError as exc:  # json.JSONDecodeError is a ValueError too
        raise RecordError(f"{where}: not valid JSON ({exc})") from None


def _find(record: Any, keys: tuple[str, ...], depth: int = 0) -> list[Any]:
    """Values of ``keys`` in ``record`` and the objects nested in it (two levels)."""
    found: list[Any] = []
    if isinstance(record, dict):
        for key, value in record.items():
            if key in keys and isinstance(value, str | int | list):
                found.append(value)
            elif depth < 2:
                found += _find(value, keys, depth + 1)
    return found


def _provenance(path: Path) -> dict[str, str]:
    """What a JSON result file says about its origin, for the folder's table."""
    versions: set[str] = set()
    hashes: set[str] = set()
    commands: list[str] = []
    seeds: set[str] = set()
    for record in records(path):
        for value in _find(record, ("code_version", "code_versions")):
            versions.update(value if isinstance(value, list) else [str(value)])
        for value in _find(record, ("content_hash", "base_dataset_hash", "dataset_hash")):
            hashes.add(str(value)[:12])
        for value in _find(record, ("seed", "seeds")):
            seeds.update(str(v) for v in (value if isinstance(value, list) else [value]))
        command = record.get("command")
        if isinstance(command, str) and command not in commands:
            commands.append(command)
    return {
        "code": ", ".join(sorted(versions)[:3]) + (" …" if len(versions) > 3 else ""),
        "dataset": ", ".join(sorted(hashes)[:3]) + (" …" if len(hashes) > 3 else ""),
        "seeds": ", ".join(sorted(seeds, key=lambda s: (len(s), s))[:6]),
        "command": commands[0]
        if len(commands) == 1
        else f"{len(commands)} commands"
        if commands
        else "",
    }


def _title(path: Path) -> str:
    for line in path.read_text().splitlines():
        if line.strip():
            return line.lstrip("# ").strip()
    return ""


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _describe(path: Path) -> dict[str, str]:
    if path.suffix in (".json", ".jsonl"):
        try:
            return {"what": "results (JSON)", **_provenance(path)}
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path}: not a readable JSON result file ({exc})") from None
    what = {".png": "plot", ".csv": "table (CSV)"}.get(path.suffix, "")
    if path.suffix == ".md":
        what = f"report: {_title(path)}"
    return {"what": what, "code": "", "dataset": "", "seeds": "", "command": ""}


def generated_part(folder: Path) -> str:
    """The file list below the marker of ``folder``'s README.md."""
    lines = [MARKER, "", *variants_table(folder), "## Files", ""]
    subfolders = sorted(p for p in folder.iterdir() if p.is_dir())
    for sub in subfolders:
        count = sum(1 for p in sub.rglob("*") if p.is_file())
        readme = sub / "README.md"
        about = f": {_title(readme)}" if readme.is_file() else ""
        lines.append(f"- [`{sub.name}/`]({sub.name}/) — {count} files{_cell(about)}")
    if subfolders:
        lines.append("")
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.name != "README.md")
    if files:
        lines += [
            "| file | what | code version | dataset (sha256) | seeds | command |",
            "|---|---|---|---|---|---|",
        ]
        for path in files:
            info = _describe(path)
            command = f"`{_cell(info['command'])}`" if info["command"].count(" ") else ""
            command = command or _cell(info["command"])
            lines.append(
                f"| [{path.name}]({path.name}) | {_cell(info['what'])} | {info['code']} | "
                f"{info['dataset']} | {info['seeds']} | {command} |"
            )
    return "\n".join(lines) + "\n"


def hand_written(readme: Path) -> str:
    """The part of a README.md above the marker (all of it, if there is none yet)."""
    if not readme.is_file():
        raise ValueError(
            f"{readme}: missing; every experiment folder needs a README.md that says what "
            "was run, what it shows and how to reproduce it"
        )
    text = readme.read_text()
    return text.split(MARKER, 1)[0].rstrip() + "\n\n"


def _first_paragraph(readme: Path) -> str:
    paragraphs = hand_written(readme).split("\n\n")
    body = [p for p in paragraphs[1:] if p.strip() and not p.startswith(("#", "```", "|"))]
    if not body:
        return ""
    text = " ".join(body[0].split())
    match = re.match(r"(.+?[.:])(?=\s+[A-Z`(]|$)", text)  # its first sentence
    return (match.group(1) if match else text).rstrip(":")


def index_page(root: Path) -> str:
    lines = [
        INDEX_TITLE,
        "",
        "One folder per experiment. Each folder's README.md says what was run, what it",
        "shows and how to reproduce it, then lists its files with the code version,",
        "dataset hash, seeds and command each one records. The investigation behind the",
        "alignment results is in [docs/log/](../log/). This page and the file lists are",
        "written by `doctor-rl results`.",
        "",
        "| folder | what it holds |",
        "|---|---|",
    ]
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        readme = folder / "README.md"
        title, about = _title(readme) if readme.is_file() else "", ""
        if readme.is_file():
            about = _first_paragraph(readme)
        lines.append(f"| [`{folder.name}/`]({folder.name}/) | **{_cell(title)}**. {_cell(about)} |")
    return "\n".join(lines) + "\n"


def expected(root: Path) -> dict[Path, str]:
    """Every README.md this module writes under ``root``, with its content."""
    pages: dict[Path, str] = {root / "README.md": index_page(root)}
    for readme in sorted(root.rglob("README.md")):
        if readme.parent != root:
            pages[readme] = hand_written(readme) + generated_part(readme.parent)
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        pages.setdefault(folder / "README.md", hand_written(folder / "README.md"))
    return pages


def write_index(root: Path, check: bool = False) -> list[Path]:
    """Rewrite the READMEs under ``root``; with ``check``, write nothing and return the
    ones that are out of date."""
    stale = []
    for path, text in expected(root).items():
        if not path.is_file() or path.read_text() != text:
            stale.append(path)
            if not check:
                write_text_atomic(path, text)
    return stale
