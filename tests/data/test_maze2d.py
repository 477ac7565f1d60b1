"""The Maze2D recipe on the real PointMaze environment."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from doctor_rl.data import minari_io
from doctor_rl.data.build import build_dataset
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.loaders import load
from doctor_rl.data.maze2d import Maze2DRecipe, MazeGrid, build_maze2d
from doctor_rl.envs import register_robotics_envs
from doctor_rl.tasks import get_task


@pytest.mark.parametrize(
    "env_id", ["PointMaze_UMaze-v3", "PointMaze_Medium-v3", "PointMaze_Large-v3"]
)
def test_grid_coordinates_agree_with_gymnasium(env_id: str) -> None:
    register_robotics_envs()
    maze: Any = gym.make(env_id).unwrapped.maze
    grid = MazeGrid(maze.maze_map, maze.maze_size_scaling)
    for cell in grid.free_cells:
        xy = maze.cell_rowcol_to_xy(np.array(cell))
        np.testing.assert_allclose(grid.cell_center(cell), xy)
        assert grid.cell_of(xy[0] + 0.3, xy[1] - 0.3) == cell


def test_shortest_path_is_connected_and_shortest() -> None:
    register_robotics_envs()
    maze: Any = gym.make("PointMaze_Medium-v3").unwrapped.maze
    grid = MazeGrid(maze.maze_map)
    start, goal = (1, 1), (6, 6)
    path = grid.shortest_path(start, goal)
    assert path[-1] == goal and len(path) == grid.distances_to(goal)[start]
    for a, b in zip([start, *path[:-1]], path, strict=True):
        assert abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1 and grid.free[b]


def test_same_seed_same_hash_other_seed_other_hash() -> None:
    a = build_maze2d("maze2d-umaze", steps=1500, seed=3, progress=False)
    b = build_maze2d("maze2d-umaze", steps=1500, seed=3, progress=False)
    c = build_maze2d("maze2d-umaze", steps=1500, seed=4, progress=False)
    assert a.content_hash() == b.content_hash()
    assert a.content_hash() != c.content_hash()


@pytest.mark.parametrize("task", ["maze2d-umaze", "maze2d-large"])
def test_noise_free_controller_reaches_its_goals(task: str) -> None:
    ds = build_maze2d(
        task, steps=20_000, seed=0, recipe=Maze2DRecipe(action_noise_std=0.0), progress=False
    )
    limit = get_task(task).max_episode_steps
    finished = ds.episode_lengths[:-1]  # the last episode is cut by the step budget
    assert finished.size >= 20
    assert (finished < limit).mean() >= 0.95
    # A reached goal means the ball rests on a cell centre when its episode ends.
    register_robotics_envs()
    grid = MazeGrid(gym.make(get_task(task).env_id).unwrapped.maze.maze_map)
    centres = np.array([grid.cell_center(c) for c in grid.free_cells])
    reached = ds.final_observations[:-1][finished < limit, :2]
    nearest = np.linalg.norm(reached[:, None] - centres[None], axis=-1).min(axis=1)
    assert (nearest < 0.15).all()


def test_recipe_shape(tiny_maze: EpisodeDataset) -> None:
    ds = tiny_maze
    assert ds.obs_dim == 4 and ds.act_dim == 2
    assert np.abs(ds.actions).max() <= 1.0
    assert not ds.terminations.any()  # continuing task: every end is a truncation
    ends = np.flatnonzero(ds.truncations)
    np.testing.assert_array_equal(ends, ds.episode_starts[1:] - 1)
    assert ds.episode_lengths.max() <= get_task("maze2d-umaze").max_episode_steps
    # Continuing: the next episode starts where the previous one left the ball.
    np.testing.assert_allclose(ds.final_observations[:-1], ds.observations[ds.episode_starts[1:-1]])
    # Rewards are D4RL's relabelling: the post-step position against the fixed goal.
    register_robotics_envs()
    grid = MazeGrid(gym.make("PointMaze_UMaze-v3").unwrapped.maze.maze_map)
    goal = np.array(grid.cell_center(get_task("maze2d-umaze").goal_cell))
    next_positions = np.empty((ds.num_steps, 2), dtype=np.float32)
    next_positions[:-1] = ds.observations[1:, :2]
    next_positions[ds.episode_starts[1:] - 1] = ds.final_observations[:, :2]
    expected = (np.linalg.norm(next_positions - goal, axis=1) <= 0.45).astype(np.float32)
    mismatch = np.abs(expected - ds.rewards) > 0
    # float32 storage of positions can flip a reward at the radius itself, nowhere else.
    assert mismatch.sum() <= 2
    assert set(np.unique(ds.rewards)) <= {0.0, 1.0} and ds.rewards.sum() > 0


def test_build_writes_minari_with_metadata(minari_root: Path) -> None:
    result = build_dataset("maze2d-umaze", steps=2000, seed=1, progress=False)
    assert result.path == minari_root / "doctor-rl" / "maze2d-umaze-v0"
    loaded = load("maze2d-umaze")
    assert loaded.content_hash() == result.metadata["content_hash"]
    meta = loaded.metadata["doctor_rl"]
    for key in (
        "recipe",
        "seed",
        "steps",
        "package_versions",
        "return_stats",
        "content_hash",
        "reference_scores",
        "code_version",
        "label",
    ):
        assert key in meta, key
    assert meta["seed"] == 1 and meta["steps"] == 2000
    assert meta["reference_scores"]["kind"] == "local"
    assert loaded.metadata["ref_max_score"] == get_task("maze2d-umaze").reference().max_score
    with pytest.raises(FileExistsError, match="--force"):
        build_dataset("maze2d-umaze", steps=2000, seed=1, progress=False)


def test_interrupted_write_leaves_nothing(
    minari_root: Path, monkeypatch: pytest.MonkeyPatch, tiny_maze: EpisodeDataset
) -> None:
    import minari.dataset._storages.hdf5_storage  # noqa: F401  (registers the subclass)
    from minari.dataset.minari_storage import MinariStorage

    def crash(self: Any, episodes: Any) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(MinariStorage, "update_episodes", crash, raising=False)
    for cls in MinariStorage.__subclasses__():
        monkeypatch.setattr(cls, "update_episodes", crash)
    with pytest.raises(KeyboardInterrupt):
        minari_io.write_minari_dataset(tiny_maze, "doctor-rl/maze2d-umaze-v0", {}, description="x")
    assert not minari_io.is_local("doctor-rl/maze2d-umaze-v0")
    assert not (minari_root / "doctor-rl" / "maze2d-umaze-v0").exists()
    assert not any(p.name.endswith("staging") for p in minari_root.parent.iterdir())


def test_adroit_build_is_refused_clearly(minari_root: Path) -> None:
    with pytest.raises(NotImplementedError, match="human demonstrations"):
        build_dataset("pen-cloned", steps=10)


def test_a_killed_write_is_cleaned_at_the_next_one_and_a_replaced_dataset_put_back(
    minari_root: Path, tiny_maze: EpisodeDataset
) -> None:
    """SIGKILL skips every `finally`: the staging folder of a killed build stays until the
    next build removes it; a --force rebuild killed between its two renames has the old
    dataset in there, which goes back to its place rather than away."""
    dataset_id = "doctor-rl/maze2d-umaze-v0"
    minari_io.write_minari_dataset(tiny_maze, dataset_id, {}, description="x")
    staging_root = minari_root.parent / f".{minari_root.name}-doctor-rl-staging"
    killed = staging_root / ("0" * 32)
    (killed / "doctor-rl").mkdir(parents=True)
    (killed / "doctor-rl" / "half-written").write_text("x")
    killed_replace = staging_root / ("1" * 32)
    killed_replace.mkdir()
    (minari_root / dataset_id).rename(killed_replace / "replaced")
    assert not minari_io.is_local(dataset_id)

    minari_io.write_minari_dataset(tiny_maze, "doctor-rl/other-v0", {}, description="x")
    assert not staging_root.exists()
    assert minari_io.is_local(dataset_id) and minari_io.is_local("doctor-rl/other-v0")


def test_a_staging_write_in_progress_is_left_alone(
    minari_root: Path, tiny_maze: EpisodeDataset
) -> None:
    from doctor_rl.core.files import locked

    staging_root = minari_root.parent / f".{minari_root.name}-doctor-rl-staging"
    busy = staging_root / ("2" * 32)
    busy.mkdir(parents=True)
    import multiprocessing

    ready, done = multiprocessing.Event(), multiprocessing.Event()

    def hold() -> None:
        with locked(busy):
            ready.set()
            done.wait(30)

    holder = multiprocessing.get_context("fork").Process(target=hold)
    holder.start()
    try:
        assert ready.wait(30)
        assert minari_io.remove_stale_staging(staging_root, minari_root) == []
        assert busy.is_dir()
    finally:
        done.set()
        holder.join(30)
    assert minari_io.remove_stale_staging(staging_root, minari_root) == [busy]
