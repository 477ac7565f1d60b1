"""Loaders and the validator: round trips on real built data, and bad files."""

from __future__ import annotations

import json
import pickle
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from doctor_rl.cli import app
from doctor_rl.data import minari_io
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.loaders import load, load_hdf5, load_minari, save_hdf5
from doctor_rl.data.validate import DatasetError, DatasetNotFoundError


def test_hdf5_round_trip_is_exact(tiny_maze: EpisodeDataset, tmp_path: Path) -> None:
    path = save_hdf5(tiny_maze, tmp_path / "umaze.hdf5")
    loaded = load_hdf5(path, task="maze2d-umaze")
    assert loaded.content_hash() == tiny_maze.content_hash()
    assert loaded.num_episodes == tiny_maze.num_episodes
    assert not list(tmp_path.glob(".*.tmp"))


def test_hdf5_without_next_observations(tiny_maze: EpisodeDataset, tmp_path: Path) -> None:
    path = save_hdf5(tiny_maze, tmp_path / "umaze.hdf5")
    with h5py.File(path, "a") as f:
        del f["next_observations"]
    loaded = load_hdf5(path)
    assert loaded.final_observations is None
    np.testing.assert_array_equal(loaded.observations, tiny_maze.observations)
    np.testing.assert_array_equal(loaded.episode_starts, tiny_maze.episode_starts)


def test_minari_round_trip_is_exact(tiny_maze: EpisodeDataset, minari_root: Path) -> None:
    minari_io.write_minari_dataset(
        tiny_maze, "test/umaze-v0", {"seed": 0}, description="test", ref_scores=(1.0, 2.0)
    )
    loaded = load_minari("test/umaze-v0", task="maze2d-umaze")
    assert loaded.content_hash() == tiny_maze.content_hash()
    assert loaded.metadata["doctor_rl"] == {"seed": 0}
    assert loaded.metadata["ref_max_score"] == 2.0
    # Minari itself reads it (other tools can too).
    import minari

    assert minari.load_dataset("test/umaze-v0").total_episodes == tiny_maze.num_episodes
    with pytest.raises(FileExistsError):
        minari_io.write_minari_dataset(tiny_maze, "test/umaze-v0", {}, description="again")


def test_missing_minari_dataset_says_how_to_get_it(minari_root: Path) -> None:
    with pytest.raises(DatasetNotFoundError, match="minari download D4RL/pointmaze/umaze-v2"):
        load_minari("D4RL/pointmaze/umaze-v2")
    with pytest.raises(DatasetNotFoundError, match="doctor-rl data build maze2d-umaze"):
        load("maze2d-umaze")


def test_dataset_errors_survive_pickling() -> None:
    """Ray sends an error raised in a worker to the driver pickled: it must arrive as the
    same class with the same fields and text (``--executor ray``'s dataset check)."""
    for error in (
        DatasetError("a.hdf5", "not finite", field="rewards", index=7),
        DatasetNotFoundError("maze2d-umaze", "run `doctor-rl data build maze2d-umaze`"),
    ):
        back = pickle.loads(pickle.dumps(error))
        assert type(back) is type(error) and str(back) == str(error)
        assert (back.source, back.field, back.index) == (error.source, error.field, error.index)


# ---------------------------------------------------------------- bad HDF5 files
def _write(path: Path, **fields: np.ndarray) -> Path:
    with h5py.File(path, "w") as f:
        for key, value in fields.items():
            f[key] = value
    return path


def _good_fields(n: int = 20, obs_dim: int = 4, act_dim: int = 2) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    timeouts = np.zeros(n, dtype=bool)
    timeouts[[9, n - 1]] = True
    return {
        "observations": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32),
        "rewards": rng.normal(size=n).astype(np.float32),
        "terminals": np.zeros(n, dtype=bool),
        "timeouts": timeouts,
    }


def _with(**changes: np.ndarray | None) -> dict[str, np.ndarray]:
    fields = _good_fields()
    for key, value in changes.items():
        if value is None:
            del fields[key]
        else:
            fields[key] = value
    return fields


def _nan_at(key: str, index: int, value: float = np.nan) -> dict[str, np.ndarray]:
    fields = _good_fields()
    fields[key] = fields[key].copy()
    fields[key][index] = value
    return fields


BAD_FILES: dict[str, tuple[Callable[[Path], Path], str | None, int | None, str]] = {
    # name: (writer, field named, index named, words in the message)
    "missing key": (lambda p: _write(p, **_with(rewards=None)), "rewards", None, "missing"),
    "empty": (
        lambda p: _write(p, **{k: v[:0] for k, v in _good_fields().items()}),
        "rewards",
        None,
        "no steps",
    ),
    "length mismatch": (
        lambda p: _write(p, **_with(actions=_good_fields()["actions"][:15])),
        "actions",
        15,
        "rows",
    ),
    "NaN observation": (
        lambda p: _write(p, **_nan_at("observations", 7)),
        "observations",
        7,
        "not finite",
    ),
    "inf reward": (
        lambda p: _write(p, **_nan_at("rewards", 12, np.inf)),
        "rewards",
        12,
        "not finite",
    ),
    "NaN action": (lambda p: _write(p, **_nan_at("actions", 3)), "actions", 3, "not finite"),
    "finite rewards whose sum overflows float32": (
        lambda p: _write(
            p, **_with(rewards=np.where(np.arange(20) >= 12, np.float32(3e38), np.float32(1)))
        ),
        "rewards",
        10,  # the episode's first step: episodes are steps 0-9 and 10-19
        "beyond float32",
    ),
    "wrong observation size": (
        lambda p: _write(p, **_with(observations=np.zeros((20, 5), np.float32))),
        "observations",
        None,
        "expects 4",
    ),
    "wrong action size": (
        lambda p: _write(p, **_with(actions=np.zeros((20, 3), np.float32))),
        "actions",
        None,
        "expects 2",
    ),
    "episode without an end": (
        lambda p: _write(p, **_with(timeouts=np.eye(1, 20, 9, dtype=bool)[0])),
        "timeouts",
        10,
        "no terminal or timeout",
    ),
    "non-numeric field": (
        lambda p: _write(p, **_with(rewards=np.array([b"x"] * 20))),
        "rewards",
        None,
        "non-numeric",
    ),
    "terminals not boolean": (
        lambda p: _write(p, **_with(terminals=np.full(20, 2.0))),
        "terminals",
        0,
        "0 or 1",
    ),
    "observations not 2-D": (
        lambda p: _write(p, **_with(observations=np.zeros(20, np.float32))),
        "observations",
        None,
        "2-D",
    ),
    "next_observations mismatch": (
        lambda p: _write(p, **_good_fields(), next_observations=np.zeros((19, 4), np.float32)),
        "next_observations",
        19,
        "declares 19 rows",
    ),
}


def _truncated_hdf5(path: Path) -> Path:
    good = _write(path.with_suffix(".good.hdf5"), **_good_fields(5000))
    data = good.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    return path


def _not_hdf5(path: Path) -> Path:
    path.write_bytes(b"this is not an HDF5 file\n" * 10)
    return path


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_validator_rejects_bad_file(name: str, tmp_path: Path) -> None:
    writer, field, index, words = BAD_FILES[name]
    path = writer(tmp_path / "bad.hdf5")
    with pytest.raises(DatasetError) as info:
        load_hdf5(path, task="maze2d-umaze")
    message = str(info.value)
    assert message.startswith(str(path)), message
    assert words in message, message
    if field is not None:
        assert f"field '{field}'" in message, message
    if index is not None:
        assert f"index {index}" in message, message
    assert "\n" not in message


@pytest.mark.parametrize("writer", [_truncated_hdf5, _not_hdf5], ids=["truncated", "not-hdf5"])
def test_unreadable_files_are_rejected(writer: Callable[[Path], Path], tmp_path: Path) -> None:
    path = writer(tmp_path / "bad.hdf5")
    with pytest.raises(DatasetError, match=str(path)):
        load_hdf5(path)


def test_open_last_episode_can_be_closed_on_request(tmp_path: Path) -> None:
    fields = _good_fields()
    fields["timeouts"][-1] = False
    path = _write(tmp_path / "open.hdf5", **fields)
    with pytest.raises(DatasetError):
        load_hdf5(path)
    ds = load_hdf5(path, close_open_last_episode=True)
    assert ds.num_episodes == 2 and ds.truncations[-1]
    assert "marked as a timeout" in ds.metadata["repairs"][0]


def test_minari_episode_without_end_is_rejected(
    tiny_maze: EpisodeDataset, minari_root: Path
) -> None:
    broken = EpisodeDataset(
        observations=tiny_maze.observations,
        actions=tiny_maze.actions,
        rewards=tiny_maze.rewards,
        terminations=tiny_maze.terminations,
        truncations=tiny_maze.truncations.copy(),
        episode_starts=tiny_maze.episode_starts,
        final_observations=tiny_maze.final_observations,
    )
    broken.truncations[tiny_maze.episode_starts[2] - 1] = False  # episode 1 has no end
    minari_io.write_minari_dataset(broken, "test/broken-v0", {}, description="broken")
    with pytest.raises(DatasetError, match=r"episode 1 ends without"):
        load_minari("test/broken-v0")


def test_cli_validate_bad_file_one_line_and_nonzero(tmp_path: Path) -> None:
    path = _write(tmp_path / "nan.hdf5", **_nan_at("observations", 4))
    result = CliRunner().invoke(app, ["data", "validate", str(path), "--task", "maze2d-umaze"])
    assert result.exit_code == 2
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert (
        len(lines) == 1
        and "nan.hdf5" in lines[0]
        and "observations" in lines[0]
        and "index 4" in lines[0]
    )


def test_cli_validate_good_file(tiny_maze: EpisodeDataset, tmp_path: Path) -> None:
    path = save_hdf5(tiny_maze, tmp_path / "good.hdf5")
    result = CliRunner().invoke(app, ["data", "validate", str(path), "--task", "maze2d-umaze"])
    assert result.exit_code == 0, result.output
    assert tiny_maze.content_hash() in result.output


@pytest.mark.parametrize("missing", ["observation_space", "action_space"])
def test_a_minari_folder_cannot_run_code(
    tiny_maze: EpisodeDataset, minari_root: Path, tmp_path: Path, missing: str
) -> None:
    """Without a stored space Minari would `gymnasium.make` the folder's env_spec, whose
    entry point here is `os:system`: loading must refuse before anything runs."""
    from typer.testing import CliRunner

    from doctor_rl.cli import app

    minari_io.write_minari_dataset(tiny_maze, "test/hostile-v0", {}, description="hostile")
    metadata_path = minari_root / "test" / "hostile-v0" / "data" / "metadata.json"
    metadata = json.loads(metadata_path.read_text())
    del metadata[missing]
    marker = tmp_path / "ran"
    metadata["env_spec"] = json.dumps(
        {
            "id": "Hostile-v0",
            "entry_point": "os:system",
            "reward_threshold": None,
            "nondeterministic": False,
            "max_episode_steps": None,
            "order_enforce": True,
            "disable_env_checker": True,
            "kwargs": {"command": f"touch {marker}"},
            "additional_wrappers": [],
            "vector_entry_point": None,
        }
    )
    metadata_path.write_text(json.dumps(metadata))
    with pytest.raises(DatasetError, match=f"no serialised {missing}.*env_spec"):
        load_minari("test/hostile-v0")
    result = CliRunner().invoke(app, ["data", "validate", "test/hostile-v0"])
    assert result.exit_code == 2, result.output
    assert (
        "refusing to rebuild it" in result.output and len(result.output.strip().splitlines()) == 1
    )
    assert not marker.exists()
    # A metadata file that is not a JSON object is refused in one line too.
    metadata_path.write_text("[1, 2]")
    with pytest.raises(DatasetError, match="must hold a JSON object, not a list"):
        load_minari("test/hostile-v0")
