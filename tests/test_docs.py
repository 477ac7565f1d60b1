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


def test_every_results_readme_and_the_index_are_up_to_date() -> None:
    """docs/results/: one folder per experiment, each with a README.md whose file list
    (and the index page) `doctor-rl results` wrote from the files as they are now."""
    from doctor_rl.experiments.results_index import write_index

    stale = write_index(ROOT / "docs" / "results", check=True)
    assert not stale, f"run `doctor-rl results` (out of date: {[str(p) for p in stale]})"


def test_the_results_index_lists_provenance_and_refuses_a_folder_without_a_page(
    tmp_path: Path,
) -> None:
    import json

    import pytest
    from typer.testing import CliRunner

    from doctor_rl.cli import app
    from doctor_rl.experiments.results_index import MARKER, write_index

    folder = tmp_path / "e9_probe"
    folder.mkdir()
    record = {"command": "doctor-rl probe --seed 3", "code_version": "0.3.0+gabc", "seed": 3}
    record["dataset"] = {"content_hash": "f" * 64}
    (folder / "probe.json").write_text(json.dumps(record))
    with pytest.raises(ValueError, match=r"e9_probe/README\.md: missing"):
        write_index(tmp_path)
    (folder / "README.md").write_text("# Probe\n\nWhat was run. More.\n")
    assert CliRunner().invoke(app, ["results", str(tmp_path), "--check"]).exit_code == 1
    assert CliRunner().invoke(app, ["results", str(tmp_path)]).exit_code == 0
    page = (folder / "README.md").read_text()
    assert page.startswith("# Probe\n\nWhat was run. More.\n\n" + MARKER)
    row = next(line for line in page.splitlines() if line.startswith("| [probe.json]"))
    assert "0.3.0+gabc" in row and "ffffffffffff" in row and "| 3 |" in row, row
    assert "`doctor-rl probe --seed 3`" in row
    assert (
        "[`e9_probe/`](e9_probe/) | **Probe**. What was run."
        in (tmp_path / "README.md").read_text()
    )
    assert CliRunner().invoke(app, ["results", str(tmp_path), "--check"]).exit_code == 0


def test_a_manifest_puts_each_variants_settings_in_the_readme_and_is_checked(
    tmp_path: Path,
) -> None:
    """Issue 41 item 5: a folder's variants carry their settings in a manifest, read from
    each variant's result file; the table refuses a missing or unlisted variant and an
    option the variant's command does not hold."""
    import json

    import pytest

    from doctor_rl.core.records import RecordError
    from doctor_rl.experiments.results_index import write_index

    folder = tmp_path / "e9_variants"
    (folder / "v01" / "wide").mkdir(parents=True)
    (folder / "README.md").write_text("# Variants\n\nWhat was run.\n")
    record = {"command": "doctor-rl probe --delta 0.5 --steps 20", "task": "hopper", "delta": 0.5}
    (folder / "v01" / "wide" / "probe.json").write_text(json.dumps(record))
    variant = {"folder": "v01/wide", "version": "0.1", "question": "a wider δ"}
    spec = {"result_file": "probe.json", "columns": {"task": "task", "delta": "δ"}}
    manifest = folder / "manifest.json"
    manifest.write_text(json.dumps({**spec, "variants": [{**variant, "options": ["--steps 20"]}]}))
    write_index(tmp_path)
    page = (folder / "README.md").read_text()
    row = next(line for line in page.splitlines() if line.startswith("| [`v01/wide/`]"))
    assert row == "| [`v01/wide/`](v01/wide/) | 0.1 | a wider δ | hopper | 0.5 | `--steps 20` |"

    manifest.write_text(json.dumps({**spec, "variants": [{**variant, "options": ["--steps 9"]}]}))
    with pytest.raises(RecordError, match=r"option '--steps 9' is not in the command"):
        write_index(tmp_path)
    (folder / "v01" / "narrow").mkdir()
    (folder / "v01" / "narrow" / "probe.json").write_text(json.dumps(record))
    manifest.write_text(json.dumps({**spec, "variants": [{**variant, "options": []}]}))
    with pytest.raises(RecordError, match=r"variant folders not in the manifest: v01/narrow"):
        write_index(tmp_path)
    gone = {"folder": "v02/gone", "version": "0.2", "question": "?", "options": []}
    listed = [{**variant, "options": []}, {**variant, "folder": "v01/narrow", "options": []}]
    manifest.write_text(json.dumps({**spec, "variants": [*listed, gone]}))
    with pytest.raises(RecordError, match=r"variant 'v02/gone': .*probe\.json does not exist"):
        write_index(tmp_path)


def test_every_result_json_is_strict_json(tmp_path: Path) -> None:
    """NaN or Infinity in a result file is refused by the index's reader (so `doctor-rl
    results` names the file), and no file under docs/results holds one."""
    import pytest

    from doctor_rl.core.records import RecordError
    from doctor_rl.experiments.results_index import records

    (tmp_path / "good.json").write_text('{"a": null, "b": 1.5}')
    (tmp_path / "bad.json").write_text('{"ranking_spearman": NaN}')
    (tmp_path / "bad.jsonl").write_text('{"a": 1}\n{"b": -Infinity}\n')
    assert list(records(tmp_path / "good.json")) == [{"a": None, "b": 1.5}]
    with pytest.raises(RecordError, match=r"bad\.json: not valid JSON \(NaN is not JSON\)"):
        list(records(tmp_path / "bad.json"))
    with pytest.raises(RecordError, match=r"bad\.jsonl:2: not valid JSON \(-Infinity"):
        list(records(tmp_path / "bad.jsonl"))
    errors = []
    for path in sorted((ROOT / "docs" / "results").rglob("*.json*")):
        try:
            list(records(path))
        except RecordError as error:
            errors.append(str(error))
    assert not errors, "\n".join(errors)
