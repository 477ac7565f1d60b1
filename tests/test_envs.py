"""Evaluation environments leave nothing behind."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest

from doctor_rl.data.maze2d import build_maze2d
from doctor_rl.envs import make_env


def test_maze_environments_leave_no_model_file_in_the_temp_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Gymnasium-Robotics writes one maze XML per environment into the temp folder and
    never removes it (535 files in a day of evaluations)."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    for task in ("maze2d-umaze", "maze2d-medium"):
        env = make_env(task)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.close()
    build_maze2d("maze2d-umaze", steps=200, seed=0, progress=False)
    assert list(tmp_path.iterdir()) == []
