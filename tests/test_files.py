"""Atomic writes."""

import json
from pathlib import Path

from doctor_rl.files import write_json


def test_write_json_leaves_no_temporary_file_and_spares_another_writers(tmp_path: Path) -> None:
    """Two sweeps write one folder's commands.json: a writer must not rename another
    process's temporary file away (it did, with one fixed temporary name)."""
    target = tmp_path / "commands.json"
    other = tmp_path / ".commands.json.tmp"  # another writer's file, mid-write
    other.write_text("half")
    write_json(target, {"a": 1})
    assert json.loads(target.read_text()) == {"a": 1}
    assert other.read_text() == "half"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".commands.json.tmp", "commands.json"]
