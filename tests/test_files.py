"""Atomic writes."""

import json
import multiprocessing
from pathlib import Path

import pytest

from doctor_rl.core.files import atomic_path, update_json, write_json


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


def _append_many(path: Path, worker: int, count: int) -> None:
    for i in range(count):
        item = [worker, i]
        update_json(path, lambda payload, item=item: payload.setdefault("items", []).append(item))


def test_update_json_from_two_processes_keeps_every_edit(tmp_path: Path) -> None:
    """Two processes appending to one JSON file (two sweeps' commands.json) lose none of
    each other's entries; an unlocked read-modify-write loses some."""
    target = tmp_path / "commands.json"
    context = multiprocessing.get_context("fork")
    workers = [context.Process(target=_append_many, args=(target, w, 60)) for w in range(2)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(timeout=60)
        assert worker.exitcode == 0
    items = json.loads(target.read_text())["items"]
    assert sorted(map(tuple, items)) == [(w, i) for w in range(2) for i in range(60)]
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_atomic_path_leaves_nothing_behind_when_the_write_fails(tmp_path: Path) -> None:
    target = tmp_path / "table.png"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("writer died")
    assert target.read_text() == "old"  # the previous file is untouched
    assert [p.name for p in tmp_path.iterdir()] == ["table.png"]  # and no temporary file
