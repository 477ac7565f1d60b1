"""Every file error names the file, and the field where there is one, in every command
that reads result files (issue 40 item 2): a damaged or incomplete JSON in ``report``,
``benchmark``, ``results`` and ``alignment-merge``, a file that is not HDF5. The run
folder's own files are covered by tests/test_run_folder.py."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from typer.testing import CliRunner

from doctor_rl.cli import app


def _cell(tmp: Path, text: str) -> list[str]:
    (tmp / "bench" / "cells").mkdir(parents=True)
    (tmp / "bench" / "cells" / "maze2d-umaze__doctor__s0.json").write_text(text)
    return ["report", str(tmp / "bench")]


def _dry_run(tmp: Path, text: str) -> list[str]:
    _cell(tmp, text)
    return ["benchmark", "--methods", "doctor", "--seeds", "1", "--out", str(tmp / "bench")]


def _results(tmp: Path, name: str, text: str) -> list[str]:
    (tmp / "results" / "exp").mkdir(parents=True)
    (tmp / "results" / "exp" / "README.md").write_text("# exp\n")
    (tmp / "results" / "exp" / name).write_text(text)
    return ["results", str(tmp / "results")]


def _merge(tmp: Path, text: str) -> list[str]:
    (tmp / "a.json").write_text(text)
    (tmp / "b.json").write_text("{}")
    files = [str(tmp / "a.json"), str(tmp / "b.json")]
    return ["experiment", "alignment-merge", *files, "--out", str(tmp / "merged")]


def _hdf5(tmp: Path) -> list[str]:
    (tmp / "data.hdf5").write_bytes(bytes(range(256)) * 8)
    return ["data", "validate", str(tmp / "data.hdf5"), "--task", "maze2d-umaze"]


CASES: dict[str, tuple[Callable[[Path], list[str]], str]] = {
    "report, cell not JSON": (
        lambda t: _cell(t, '{"cell": '),
        "maze2d-umaze__doctor__s0.json: not valid JSON",
    ),
    "report, cell lacks a field": (
        lambda t: _cell(t, '{"cell": {"task": "maze2d-umaze"}}'),
        "maze2d-umaze__doctor__s0.json: field 'cell.method' is missing",
    ),
    "report, cell not an object": (
        lambda t: _cell(t, "[1, 2]"),
        "maze2d-umaze__doctor__s0.json: must hold a JSON object",
    ),
    "benchmark --dry-run, cell not JSON": (
        lambda t: [*_dry_run(t, "{"), "--dry-run"],
        "maze2d-umaze__doctor__s0.json: not valid JSON",
    ),
    "results, JSON": (lambda t: _results(t, "x.json", '{"a": '), "x.json: not valid JSON"),
    "results, JSON lines": (
        lambda t: _results(t, "x.jsonl", '{"a": 1}\n{"b": \n'),
        "x.jsonl:2: not valid JSON",
    ),
    "alignment-merge, not JSON": (lambda t: _merge(t, "[1"), "a.json: not valid JSON"),
    "alignment-merge, not an alignment.json": (
        lambda t: _merge(t, '{"task": "maze2d-umaze"}'),
        "a.json: field",
    ),
    "data validate, not HDF5": (_hdf5, "data.hdf5: is not a readable HDF5 file"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_damaged_file_is_named_in_one_line(case: str, tmp_path: Path, minari_root: Path) -> None:
    make, message = CASES[case]
    result = CliRunner().invoke(app, make(tmp_path))
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines
