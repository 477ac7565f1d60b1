"""The main job on Maze2D: its table, plot and JSON, and its torch threads (fixed by the
stage, recorded, the caller's given back)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from doctor_rl.cli import app


def test_quickstart_on_maze2d_writes_table_and_plot_at_its_own_threads(
    minari_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The table, plot and JSON; and the torch threads: the table depends on their count
    (a 1-core host gave another table from the same data), so the job trains and
    evaluates at the stage's count, whatever the machine or the caller set, says so in
    its JSON and table, and gives the caller's count back."""
    import doctor_rl.evaluate as evaluate_module
    from doctor_rl.experiments.quickstart import STAGES, format_table, run_quickstart

    seen: list[int] = []
    real = evaluate_module.evaluate_targets

    def spy(*args: object, **kwargs: object) -> object:
        seen.append(torch.get_num_threads())
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(evaluate_module, "evaluate_targets", spy)
    callers = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        out = tmp_path / "qs"
        summary = run_quickstart(
            out,
            task="maze2d-umaze",
            dataset_steps=2000,
            preset_name="tiny",
            episodes=2,
            num_candidates=2,
            progress=False,
        )
        assert torch.get_num_threads() == 1  # the caller's count, given back
    finally:
        torch.set_num_threads(callers)
    names = [row["target"] for row in summary["rows"]]
    assert names == ["p10", "p30", "p50", "p70", "p90", "max", "1.25×max"]
    targets = [row["target_return"] for row in summary["rows"]]
    assert targets == sorted(targets) and targets[0] > 0  # rewarded episodes only
    assert summary["rows"][5]["target_return"] == summary["dataset_return_min_max_median"][1]
    assert summary["rows"][-1]["target_return"] > summary["dataset_return_min_max_median"][1]
    assert [row["graded"] for row in summary["rows"]] == [True] * 5 + [False] * 2
    assert (out / "quickstart.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = format_table(summary)
    assert "| 1.25×max |" in table and "rises with the target at every step" in table
    assert "at the data's deciles (p10, p30, p50, p70, p90)" in table
    assert json.loads((out / "quickstart.json").read_text())["rows"] == summary["rows"]
    assert STAGES["maze2d-umaze"].threads == 2
    assert seen == [2] and summary["threads"] == 2
    assert json.loads((out / "run" / "config.json").read_text())["runtime"]["threads"] == 2
    assert json.loads((out / "quickstart.json").read_text())["threads"] == 2
    assert ", 2 torch threads," in table


def test_quickstart_refuses_a_thread_count_below_one() -> None:
    result = CliRunner().invoke(app, ["quickstart", "--threads", "0"])
    assert result.exit_code == 2
    assert "--threads" in result.output and "at least 1" in result.output


def test_run_quickstart_refuses_zero_threads_before_building_anything(tmp_path: Path) -> None:
    from doctor_rl.experiments.quickstart import run_quickstart

    with pytest.raises(ValueError, match="--threads must be at least 1, got 0"):
        run_quickstart(tmp_path / "qs", threads=0, progress=False)
    assert not (tmp_path / "qs").exists()
