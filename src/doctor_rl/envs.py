"""Evaluation environments, built from the task registry (D4RL's protocols on Gymnasium)."""

from __future__ import annotations

import contextlib
import io
import tempfile
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from doctor_rl.tasks import Task, get_task

_registered = False


def register_robotics_envs() -> None:
    """Register Gymnasium-Robotics' environments (PointMaze, Adroit) once."""
    global _registered
    if not _registered:
        # Gymnasium-Robotics prints a notice about Adroit *Dense* reward changes at
        # import (farama_notifications); no task here uses those envs.
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        _registered = True


_DictObs = dict[str, np.ndarray]


def remove_generated_xml(env: gym.Env[Any, Any]) -> None:
    """Delete the maze model file Gymnasium-Robotics writes into the system temp folder
    for every maze environment it builds and never removes (one per evaluation episode:
    535 files in a day here). MuJoCo has read it into the model by then."""
    generated = getattr(env.unwrapped, "tmp_xml_file_path", None)
    if isinstance(generated, str):
        path = Path(generated)
        if path.suffix == ".xml" and path.parent == Path(tempfile.gettempdir()):
            path.unlink(missing_ok=True)


class MazeEvaluation(gym.Wrapper[np.ndarray, np.ndarray, _DictObs, np.ndarray]):
    """D4RL's Maze2D evaluation on Gymnasium-Robotics PointMaze.

    The goal sits exactly at the centre of D4RL's goal cell (Gymnasium would add
    up to ±0.25 of noise), the start is a random free cell, the task is continuing
    (reward keeps coming while the ball stays at the goal), and the observation is
    D4RL's ``[x, y, vx, vy]``.
    """

    def __init__(self, env: gym.Env[_DictObs, np.ndarray], goal_cell: tuple[int, int]):
        # Gymnasium types Wrapper.__init__ with the wrapper's own observation type.
        super().__init__(env)  # type: ignore[arg-type]
        self.goal_cell = np.array(goal_cell)
        self.observation_space = env.observation_space["observation"]  # type: ignore[index]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(
            seed=seed, options={"goal_cell": self.goal_cell, **(options or {})}
        )
        maze_env: Any = self.env.unwrapped
        maze_env.goal = maze_env.maze.cell_rowcol_to_xy(self.goal_cell)
        maze_env.update_target_site_pos()
        return obs["observation"], info

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs["observation"], reward, terminated, truncated, info


def make_env(task: str | Task, render_mode: str | None = None) -> gym.Env[np.ndarray, np.ndarray]:
    """The evaluation environment of a task, with D4RL's episode length."""
    resolved = get_task(task) if isinstance(task, str) else task
    register_robotics_envs()
    env = gym.make(
        resolved.env_id,
        max_episode_steps=resolved.max_episode_steps,
        render_mode=render_mode,
        **dict(resolved.env_kwargs),
    )
    if resolved.family == "maze2d":
        assert resolved.goal_cell is not None
        remove_generated_xml(env)
        return MazeEvaluation(env, resolved.goal_cell)
    return env
