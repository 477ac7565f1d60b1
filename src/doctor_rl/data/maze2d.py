"""D4RL's Maze2D recipe, rebuilt on Gymnasium-Robotics PointMaze.

D4RL (``scripts/generation/generate_maze2d_datasets.py`` and its waypoint
controller) drove the point mass through the maze and never reset it:

- a goal cell is drawn uniformly from the free cells, the goal position is its
  centre plus uniform ±0.1 jitter;
- the controller plans the shortest path over the maze cells, puts a waypoint at
  each cell centre (jittered by up to 0.2 cell) and the last one at the goal
  cell's centre, and applies PD control ``a = clip(10·(waypoint − pos) − 1·vel, −1, 1)``;
- Gaussian action noise σ = 0.5 is added, then the action is clipped;
- when the goal is reached (within 0.1 of the goal cell's centre, moving less than
  0.1 per step) or the episode's step limit hits, that step ends the episode and a
  new goal is drawn — the ball is not reset.

Rewards are then relabelled, as D4RL did (``relabel_maze2d_rewards.py``), against
the task's *fixed evaluation goal* (the centre of D4RL's goal cell), on the ball's
position after the step, exactly as the evaluation environment computes them:
sparse ``1(d ≤ 0.45)`` or dense ``exp(−d)``.

Episode ends are stored as *truncations*: the task is continuing, nothing
terminates. D4RL's script kept the pre-step observation after an episode end (a
bug); here the next episode starts from where the ball really is. The last
episode, cut by the step budget, is marked truncated too.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.tasks import LOCAL_LABEL, Task, get_task

Cell = tuple[int, int]
SUCCESS_RADIUS = 0.45  # Gymnasium-Robotics PointMaze's goal radius (D4RL used 0.5)
# Neighbour order fixes the tie-break between equally short paths.
_MOVES: tuple[Cell, ...] = ((-1, 0), (1, 0), (0, -1), (0, 1))


class MazeGrid:
    """Cells of a Gymnasium-Robotics maze map and their coordinates (centred frame)."""

    def __init__(self, maze_map: Sequence[Sequence[int | str]], scale: float = 1.0):
        self.free = np.array([[cell != 1 for cell in row] for row in maze_map], dtype=bool)
        self.rows, self.cols = self.free.shape
        self.scale = scale
        self.free_cells: list[Cell] = [(int(r), int(c)) for r, c in np.argwhere(self.free)]
        self._distance_cache: dict[Cell, np.ndarray] = {}

    def cell_center(self, cell: Cell) -> tuple[float, float]:
        row, col = cell
        x = (col + 0.5) * self.scale - self.cols * self.scale / 2
        y = self.rows * self.scale / 2 - (row + 0.5) * self.scale
        return x, y

    def cell_of(self, x: float, y: float) -> Cell:
        col = math.floor((x + self.cols * self.scale / 2) / self.scale)
        row = math.floor((self.rows * self.scale / 2 - y) / self.scale)
        row = min(max(row, 0), self.rows - 1)
        col = min(max(col, 0), self.cols - 1)
        if self.free[row, col]:
            return row, col
        # The ball's centre can graze a wall cell's edge: use the nearest free cell.
        return min(
            self.free_cells,
            key=lambda c: (self.cell_center(c)[0] - x) ** 2 + (self.cell_center(c)[1] - y) ** 2,
        )

    def distances_to(self, goal: Cell) -> np.ndarray:
        """Breadth-first step counts from every free cell to ``goal`` (−1 where unreachable)."""
        if goal not in self._distance_cache:
            distance = np.full(self.free.shape, -1, dtype=np.int64)
            distance[goal] = 0
            queue = deque([goal])
            while queue:
                row, col = queue.popleft()
                for d_row, d_col in _MOVES:
                    nxt = (row + d_row, col + d_col)
                    if (
                        0 <= nxt[0] < self.rows
                        and 0 <= nxt[1] < self.cols
                        and self.free[nxt]
                        and distance[nxt] < 0
                    ):
                        distance[nxt] = distance[row, col] + 1
                        queue.append(nxt)
            self._distance_cache[goal] = distance
        return self._distance_cache[goal]

    def shortest_path(self, start: Cell, goal: Cell) -> list[Cell]:
        """Cells after ``start`` up to and including ``goal``."""
        distance = self.distances_to(goal)
        if distance[start] < 0:
            raise ValueError(f"cell {goal} cannot be reached from {start}")
        path, cell = [], start
        while cell != goal:
            for d_row, d_col in _MOVES:
                nxt = (cell[0] + d_row, cell[1] + d_col)
                if (
                    0 <= nxt[0] < self.rows
                    and 0 <= nxt[1] < self.cols
                    and distance[nxt] == distance[cell] - 1
                ):
                    cell = nxt
                    break
            path.append(cell)
        return path


@dataclass(frozen=True)
class ControllerConfig:
    p_gain: float = 10.0
    d_gain: float = -1.0
    solve_radius: float = 0.1  # a waypoint counts as reached within this distance...
    settle_displacement: float = 0.1  # ...when the ball moves less than this per step
    waypoint_jitter: float = 0.2  # waypoints are cell centres minus U(0, jitter) per axis


class WaypointController:
    """D4RL's waypoint controller over the maze cells (our own implementation)."""

    def __init__(self, grid: MazeGrid, rng: np.random.Generator, config: ControllerConfig):
        self.grid = grid
        self.rng = rng
        self.config = config
        self.goal_cell: Cell | None = None
        self._goal_xy = (0.0, 0.0)
        self._waypoints: list[tuple[float, float]] = []
        self._index = 0
        self._previous = (0.0, 0.0)

    def set_goal(self, goal_cell: Cell, x: float, y: float) -> None:
        self.goal_cell = goal_cell
        self._goal_xy = self.grid.cell_center(goal_cell)
        path = self.grid.shortest_path(self.grid.cell_of(x, y), goal_cell)
        jitter = self.config.waypoint_jitter
        self._waypoints = []
        for cell in path[:-1]:
            cx, cy = self.grid.cell_center(cell)
            # D4RL subtracts U(0, 0.2) from both grid coordinates (row, col); in the
            # centred frame a larger row is a smaller y.
            d_row, d_col = self.rng.uniform(0.0, jitter, size=2)
            self._waypoints.append((cx - d_col, cy + d_row))
        self._waypoints.append(self._goal_xy)
        self._index = 0
        self._previous = (x, y)

    def act(self, x: float, y: float, vx: float, vy: float) -> tuple[np.ndarray, bool]:
        """The PD action toward the current waypoint, and whether the goal is reached."""
        cfg = self.config
        gx, gy = self._goal_xy
        displacement = math.hypot(self._previous[0] - x, self._previous[1] - y)
        settled = displacement < cfg.settle_displacement
        solved = math.hypot(gx - x, gy - y) < cfg.solve_radius and settled
        wx, wy = self._goal_xy if solved else self._waypoints[self._index]
        action = np.array(
            [cfg.p_gain * (wx - x) + cfg.d_gain * vx, cfg.p_gain * (wy - y) + cfg.d_gain * vy]
        )
        if (
            not solved
            and settled
            and math.hypot(wx - x, wy - y) < cfg.solve_radius
            and self._index < len(self._waypoints) - 1
        ):
            self._index += 1
        self._previous = (x, y)
        return np.clip(action, -1.0, 1.0), solved


@dataclass(frozen=True)
class Maze2DRecipe:
    action_noise_std: float = 0.5
    goal_jitter: float = 0.1  # goal position = goal cell centre + U(−jitter, jitter) per axis
    controller: ControllerConfig = ControllerConfig()

    def describe(self, task: Task) -> dict[str, Any]:
        return {
            "name": "d4rl-maze2d-waypoint",
            "label": LOCAL_LABEL,
            "env_id": task.env_id,
            "env_kwargs": {"continuing_task": True, "reset_target": False},
            "episode_step_limit": task.max_episode_steps,
            "episode_end": "goal reached or step limit; stored as a truncation",
            "reward": f"{task.reward_type}, relabelled against the fixed evaluation goal cell "
            f"{task.goal_cell} (D4RL relabel_maze2d_rewards.py), post-step position, "
            f"radius {SUCCESS_RADIUS}",
            **asdict(self),
        }


def build_maze2d(
    task_name: str,
    steps: int | None = None,
    seed: int = 0,
    recipe: Maze2DRecipe | None = None,
    progress: bool = True,
) -> EpisodeDataset:
    """Run D4RL's Maze2D recipe for ``steps`` steps (D4RL's size by default)."""
    import gymnasium as gym

    from doctor_rl.envs import register_robotics_envs, remove_generated_xml

    task = get_task(task_name)
    if task.family != "maze2d":
        raise ValueError(f"{task_name} is not a Maze2D task")
    recipe = recipe or Maze2DRecipe()
    steps = steps or task.default_build_steps
    assert steps is not None
    if steps < 1:
        raise ValueError(f"steps must be positive, got {steps}")
    register_robotics_envs()
    env: Any = gym.make(task.env_id, continuing_task=True, reset_target=False).unwrapped
    remove_generated_xml(env)
    rng = np.random.default_rng(seed)
    grid = MazeGrid(env.maze.maze_map, env.maze.maze_size_scaling)
    controller = WaypointController(grid, rng, recipe.controller)

    observations = np.empty((steps, task.obs_dim), dtype=np.float32)
    actions = np.empty((steps, task.act_dim), dtype=np.float32)
    rewards = np.empty(steps, dtype=np.float32)
    ends = np.zeros(steps, dtype=bool)
    finals: list[np.ndarray] = []

    def new_goal(x: float, y: float) -> None:
        cell = grid.free_cells[int(rng.integers(len(grid.free_cells)))]
        cx, cy = grid.cell_center(cell)
        jitter = rng.uniform(-recipe.goal_jitter, recipe.goal_jitter, size=2)
        env.goal = np.array([cx + jitter[0], cy + jitter[1]])
        env.update_target_site_pos()
        controller.set_goal(cell, x, y)

    assert task.goal_cell is not None
    eval_goal = grid.cell_center(task.goal_cell)
    dense = task.reward_type == "dense"
    obs = env.reset(seed=seed)[0]["observation"]
    new_goal(float(obs[0]), float(obs[1]))
    episode_step = 0
    bar = _progress_bar(steps, task_name, progress)
    for t in range(steps):
        x, y, vx, vy = (float(v) for v in obs)
        action, reached = controller.act(x, y, vx, vy)
        action = np.clip(action + rng.normal(0.0, recipe.action_noise_std, size=2), -1.0, 1.0)
        episode_step += 1
        end = reached or episode_step >= task.max_episode_steps or t == steps - 1
        observations[t] = obs
        actions[t] = action
        obs = env.step(action)[0]["observation"]
        # D4RL relabels the rewards against the fixed evaluation goal
        # (scripts/generation/relabel_maze2d_rewards.py), not the goal the controller chased.
        distance = math.hypot(float(obs[0]) - eval_goal[0], float(obs[1]) - eval_goal[1])
        rewards[t] = math.exp(-distance) if dense else float(distance <= SUCCESS_RADIUS)
        if end:
            ends[t] = True
            finals.append(obs.astype(np.float32))
            episode_step = 0
            new_goal(float(obs[0]), float(obs[1]))
        if bar is not None and (t + 1) % 5000 == 0:
            bar.update(5000)
    if bar is not None:
        bar.update(steps - bar.n)
        bar.close()
    env.close()

    starts = np.concatenate([[0], np.flatnonzero(ends) + 1]).astype(np.int64)
    return EpisodeDataset(
        observations=observations,
        actions=actions,
        rewards=rewards,
        terminations=np.zeros(steps, dtype=bool),
        truncations=ends,
        episode_starts=starts,
        final_observations=np.stack(finals),
        source=f"built:{task.local_dataset_id}",
        metadata={"recipe": recipe.describe(task), "seed": seed, "steps": steps},
    )


def _progress_bar(total: int, name: str, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=f"build {name}", unit="step", unit_scale=True, mininterval=0.5)


def reference_returns(
    task_name: str, policy: str, episodes: int = 100, seed: int = 0
) -> np.ndarray:
    """Returns of ``policy`` ("random" or "controller", noise-free) under the task's
    evaluation protocol (:func:`doctor_rl.envs.make_env`): the local reference scores."""
    from doctor_rl.envs import make_env

    task = get_task(task_name)
    if policy not in ("random", "controller"):
        raise ValueError(f"policy must be 'random' or 'controller', got {policy!r}")
    assert task.goal_cell is not None
    env = make_env(task)
    env.action_space.seed(seed)
    maze: Any = env.unwrapped
    grid = MazeGrid(maze.maze.maze_map, maze.maze.maze_size_scaling)
    controller = WaypointController(grid, np.random.default_rng(seed), ControllerConfig())
    returns = np.zeros(episodes)
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        controller.set_goal(task.goal_cell, float(obs[0]), float(obs[1]))
        done = False
        while not done:
            if policy == "random":
                action = env.action_space.sample()
            else:
                action, _ = controller.act(*(float(v) for v in obs))
            obs, reward, terminated, truncated, _ = env.step(action)
            returns[episode] += float(reward)
            done = terminated or truncated
    env.close()
    return returns
