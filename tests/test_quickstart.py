"""The main job's torch threads: fixed by the stage, recorded, and the caller's given back."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from doctor_rl.cli import app


def test_quickstart_pins_its_torch_threads_and_gives_the_callers_back(
    minari_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The table depends on torch's thread count (a 1-core host gave another table from
    the same data), so the job trains and evaluates at the stage's count, whatever the
    machine or the caller set, and says so in its JSON and table."""
    import doctor_rl.evaluate as evaluate_module
    from doctor_rl.experiments import quickstart as job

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
        summary = job.run_quickstart(
            out,
            task="maze2d-umaze",
            dataset_steps=2000,
            preset_name="tiny",
            episodes=1,
            num_candidates=2,
            progress=False,
        )
        assert torch.get_num_threads() == 1  # the caller's count, given back
    finally:
        torch.set_num_threads(callers)
    assert job.STAGES["maze2d-umaze"].threads == 2
    assert seen == [2] and summary["threads"] == 2
    assert json.loads((out / "run" / "config.json").read_text())["runtime"]["threads"] == 2
    assert json.loads((out / "quickstart.json").read_text())["threads"] == 2
    assert ", 2 torch threads," in job.format_table(summary)


def test_quickstart_refuses_a_thread_count_below_one() -> None:
    result = CliRunner().invoke(app, ["quickstart", "--threads", "0"])
    assert result.exit_code == 2
    assert "--threads" in result.output and "at least 1" in result.output


def test_run_quickstart_refuses_zero_threads_before_building_anything(tmp_path: Path) -> None:
    from doctor_rl.experiments.quickstart import run_quickstart

    with pytest.raises(ValueError, match="--threads must be at least 1, got 0"):
        run_quickstart(tmp_path / "qs", threads=0, progress=False)
    assert not (tmp_path / "qs").exists()
