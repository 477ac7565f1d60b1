from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from doctor_rl.envs import make_env
from doctor_rl.tasks import TASKS, get_task, normalized_score, task_names

RESULTS = (
    Path(__file__).resolve().parents[1]
    / "docs"
    / "results"
    / "datasets"
    / "maze2d_reference_scores.json"
)


def test_registry_covers_the_paper_tasks() -> None:
    for name in (
        "maze2d-umaze",
        "maze2d-medium-dense",
        "hopper-medium-replay",
        "walker2d-medium-expert",
        "halfcheetah-medium",
        "pen-cloned",
        "door-cloned",
        "hammer-cloned",
    ):
        assert name in TASKS
    assert len(task_names("maze2d")) == 6
    with pytest.raises(KeyError, match="unknown task"):
        get_task("maze3d")


def test_normalized_score() -> None:
    hopper = get_task("hopper-medium")
    np.testing.assert_allclose(
        normalized_score(hopper, [hopper.d4rl_reference.min_score, 3234.3]), [0.0, 100.0]
    )
    umaze = get_task("maze2d-umaze")
    assert umaze.default_reference == "local"
    np.testing.assert_allclose(
        normalized_score("maze2d-umaze", umaze.local_reference.max_score), [100.0]
    )
    np.testing.assert_allclose(normalized_score("maze2d-umaze", 161.86, reference="d4rl"), [100.0])


def test_local_maze_references_match_the_measurement() -> None:
    measured = json.loads(RESULTS.read_text())["results"]
    for name in task_names("maze2d"):
        ref = get_task(name).reference("local")
        assert ref.min_score == measured[name]["random_mean"]
        assert ref.max_score == measured[name]["controller_mean"]


def test_maze_evaluation_protocol() -> None:
    task = get_task("maze2d-umaze")
    env = make_env(task)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4,)
    goal = env.unwrapped.goal  # type: ignore[attr-defined]
    np.testing.assert_allclose(goal, env.unwrapped.maze.cell_rowcol_to_xy(np.array(task.goal_cell)))  # type: ignore[attr-defined]
    starts = set()
    for seed in range(8):
        obs, _ = env.reset(seed=seed)
        starts.add(tuple(np.round(obs[:2])))
        np.testing.assert_allclose(env.unwrapped.goal, goal)  # type: ignore[attr-defined]
    assert len(starts) > 1  # random start cells
    steps, done = 0, False
    while not done:
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        steps += 1
        done = terminated or truncated
    assert steps == task.max_episode_steps and not terminated
