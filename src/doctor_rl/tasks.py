"""The task registry: what a task name means.

For each task: its evaluation environment (Gymnasium id, kwargs, episode length,
following D4RL's protocol), the sizes a dataset must have, where its data comes
from (a locally built Minari dataset, an official Minari id), and the reference
scores of the normalised score ``100 · (G − G_min) / (G_max − G_min)``.

Two kinds of reference exist (DATA.md):
- ``d4rl``: D4RL's published random / expert returns. Right for real D4RL data.
- ``local``: this project's own, measured on Gymnasium-Robotics PointMaze with the
  evaluation protocol below, by ``python -m benchmarks.data.maze2d_reference_scores``
  (results in ``docs/results/datasets/maze2d_reference_scores.json``). D4RL's Maze2D numbers
  do not transfer to Gymnasium's maze (centred frame, 0.45 success radius), so
  scores on locally built Maze2D data use these, labelled "D4RL-style (local)".

This module is plain data: it imports neither Gymnasium nor torch.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

Family = Literal["maze2d", "locomotion", "adroit"]
ReferenceKind = Literal["d4rl", "local"]

LOCAL_NAMESPACE = "doctor-rl"
LOCAL_LABEL = "D4RL-style (local)"


@dataclass(frozen=True)
class ReferenceScores:
    min_score: float  # a random policy's mean return
    max_score: float  # an expert's mean return
    source: str  # where the two numbers come from

    def normalize(self, returns: ArrayLike) -> NDArray[np.float64]:
        span = self.max_score - self.min_score
        return 100.0 * (np.asarray(returns, dtype=np.float64) - self.min_score) / span


@dataclass(frozen=True)
class Task:
    name: str
    family: Family
    env_id: str  # Gymnasium id of the evaluation environment
    max_episode_steps: int  # D4RL's evaluation episode length
    obs_dim: int
    act_dim: int
    d4rl_reference: ReferenceScores
    local_reference: ReferenceScores | None = None
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    minari_id: str | None = None  # the official Minari dataset for this task, if any
    obs_key: str | None = None  # key of the flat observation in a Dict observation space
    goal_cell: tuple[int, int] | None = None  # Maze2D: D4RL's fixed evaluation goal (row, col)
    maze: str | None = None  # Maze2D: umaze / medium / large
    reward_type: str | None = None  # Maze2D: sparse / dense
    default_build_steps: int | None = None  # D4RL's dataset size, for local builds

    @property
    def local_dataset_id(self) -> str:
        """The Minari id of the dataset ``doctor-rl data build`` writes for this task."""
        return f"{LOCAL_NAMESPACE}/{self.name}-v0"

    @property
    def default_reference(self) -> ReferenceKind:
        """Local references where this project defines them (locally built Maze2D)."""
        return "local" if self.local_reference is not None else "d4rl"

    def reference(self, kind: ReferenceKind | None = None) -> ReferenceScores:
        kind = kind or self.default_reference
        if kind == "local":
            if self.local_reference is None:
                raise ValueError(f"task {self.name} has no local reference scores")
            return self.local_reference
        return self.d4rl_reference

    def check_target_return(
        self, value: float, option: str = "target return", asked: str | None = None
    ) -> float:
        """Refuse a target return no policy on this task comes near: more than
        ``TARGET_MARGIN`` × the largest reference score (|min| or |max|) away from zero.
        Far beyond what the data holds is a question the paper asks (up to 3× its best
        return); 1e308 drives MuJoCo unstable ("Nan, Inf or huge value in CTRL").
        ``asked``: how the error names the value (a score converted to a return)."""
        ref = self.reference()
        bound = TARGET_MARGIN * max(abs(ref.min_score), abs(ref.max_score))
        if not math.isfinite(value) or abs(value) > bound:
            raise ValueError(
                f"{asked or f'{option} {value:g}'} is far outside what {self.name} can "
                "reach: allowed "
                f"|return| ≤ {bound:g} ({TARGET_MARGIN:g} × its largest reference score)"
            )
        return value


# How far past the reference scores a target return may lie (Task.check_target_return).
TARGET_MARGIN = 10.0


def _d4rl(min_score: float, max_score: float) -> ReferenceScores:
    return ReferenceScores(min_score, max_score, "D4RL published reference scores (DATA.md)")


_MAZE_REFERENCE_SOURCE = (
    "doctor-rl local: mean return over 100 evaluation episodes of a uniform random "
    "policy (min) and the noise-free waypoint controller (max); "
    "`python -m benchmarks.data.maze2d_reference_scores`, "
    "docs/results/datasets/maze2d_reference_scores.json"
)

# Measured by benchmarks/data/maze2d_reference_scores.py (seed 0, 100 episodes); a test
# checks these constants against docs/results/datasets/maze2d_reference_scores.json.
_LOCAL_MAZE_REFERENCES: dict[str, tuple[float, float]] = {
    "maze2d-umaze": (13.34, 213.24),
    "maze2d-umaze-dense": (52.557, 228.376),
    "maze2d-medium": (21.48, 427.68),
    "maze2d-medium-dense": (52.731, 443.258),
    "maze2d-large": (6.18, 565.15),
    "maze2d-large-dense": (38.674, 586.48),
}

_MAZES: dict[str, dict[str, Any]] = {
    # D4RL maze2d-*-v1: goal cell of the maze spec ('G'), evaluation episode length.
    "umaze": {"env": "PointMaze_UMaze", "goal_cell": (1, 1), "steps": 300, "size": 1_000_000},
    "medium": {"env": "PointMaze_Medium", "goal_cell": (6, 6), "steps": 600, "size": 2_000_000},
    "large": {"env": "PointMaze_Large", "goal_cell": (7, 9), "steps": 800, "size": 4_000_000},
}

_MAZE_D4RL = {
    ("umaze", "sparse"): _d4rl(23.85, 161.86),
    ("medium", "sparse"): _d4rl(13.13, 277.39),
    ("large", "sparse"): _d4rl(6.7, 273.99),
    ("umaze", "dense"): _d4rl(68.537689, 193.6629),
    ("medium", "dense"): _d4rl(44.264742, 297.4553),
    ("large", "dense"): _d4rl(30.569041, 303.4857),
}

_LOCOMOTION = {
    # name: (env id, obs dim, act dim, D4RL min, D4RL max)
    "hopper": ("Hopper-v5", 11, 3, -20.272305, 3234.3),
    "walker2d": ("Walker2d-v5", 17, 6, 1.629008, 4592.3),
    "halfcheetah": ("HalfCheetah-v5", 17, 6, -280.178953, 12135.0),
}
_LOCOMOTION_KINDS = ("random", "medium", "medium-replay", "expert", "medium-expert")
# Minari's own mujoco datasets (no medium-replay and no random there).
_MINARI_LOCOMOTION = {"medium": "medium", "expert": "expert", "medium-expert": "medium-expert"}

_ADROIT = {
    # name: (env id, obs dim, act dim, D4RL episode length, D4RL min, D4RL max)
    "pen": ("AdroitHandPen-v1", 45, 24, 100, 96.262799, 3076.8331),
    "door": ("AdroitHandDoor-v1", 39, 28, 200, -56.512833, 2880.5693),
    "hammer": ("AdroitHandHammer-v1", 46, 26, 200, -274.856578, 12794.1348),
}


def _build_registry() -> dict[str, Task]:
    tasks: dict[str, Task] = {}
    for maze, spec in _MAZES.items():
        for reward_type in ("sparse", "dense"):
            name = f"maze2d-{maze}" + ("-dense" if reward_type == "dense" else "")
            local = _LOCAL_MAZE_REFERENCES.get(name)
            tasks[name] = Task(
                name=name,
                family="maze2d",
                env_id=spec["env"] + ("Dense" if reward_type == "dense" else "") + "-v3",
                env_kwargs={"continuing_task": True, "reset_target": False},
                max_episode_steps=spec["steps"],
                obs_dim=4,
                act_dim=2,
                d4rl_reference=_MAZE_D4RL[(maze, reward_type)],
                local_reference=None
                if local is None
                else ReferenceScores(*local, _MAZE_REFERENCE_SOURCE),
                minari_id=f"D4RL/pointmaze/{maze}"
                + ("-dense" if reward_type == "dense" else "")
                + "-v2",
                obs_key="observation",
                goal_cell=spec["goal_cell"],
                maze=maze,
                reward_type=reward_type,
                default_build_steps=spec["size"],
            )

    def locomotion(robot: str, kind: str, **extra: Any) -> Task:
        env_id, obs_dim, act_dim, lo, hi = _LOCOMOTION[robot]
        return Task(
            name=f"{robot}-{kind}",
            family="locomotion",
            env_id=env_id,
            max_episode_steps=1000,
            obs_dim=obs_dim,
            act_dim=act_dim,
            d4rl_reference=_d4rl(lo, hi),
            **extra,
        )

    for robot in _LOCOMOTION:
        for kind in _LOCOMOTION_KINDS:
            minari_kind = _MINARI_LOCOMOTION.get(kind)
            tasks[f"{robot}-{kind}"] = locomotion(
                robot,
                kind,
                minari_id=None if minari_kind is None else f"mujoco/{robot}/{minari_kind}-v0",
                default_build_steps=2_000_000 if kind == "medium-expert" else 1_000_000,
            )
    # Not a D4RL dataset: every transition of a short behaviour run (weak to good), the
    # medium-replay recipe at a small scale, built in about a minute. The README's main
    # job dials returns on it (doctor_rl.data.locomotion, "short-replay").
    tasks["hopper-short-replay"] = locomotion("hopper", "short-replay")
    for tool, (env_id, obs_dim, act_dim, steps, lo, hi) in _ADROIT.items():
        name = f"{tool}-cloned"
        tasks[name] = Task(
            name=name,
            family="adroit",
            env_id=env_id,
            max_episode_steps=steps,
            obs_dim=obs_dim,
            act_dim=act_dim,
            d4rl_reference=_d4rl(lo, hi),
            minari_id=f"D4RL/{tool}/cloned-v2",
        )
    return tasks


TASKS: dict[str, Task] = _build_registry()


def get_task(name: str) -> Task:
    try:
        return TASKS[name]
    except KeyError:
        known = ", ".join(sorted(TASKS))
        raise KeyError(f"unknown task '{name}'; known tasks: {known}") from None


def task_names(family: Family | None = None) -> list[str]:
    return [name for name, task in TASKS.items() if family is None or task.family == family]


def normalized_score(
    task: str | Task, returns: ArrayLike, reference: ReferenceKind | None = None
) -> NDArray[np.float64]:
    """``100 · (G − G_min) / (G_max − G_min)`` with the task's (or the named) reference."""
    resolved = get_task(task) if isinstance(task, str) else task
    return resolved.reference(reference).normalize(returns)
