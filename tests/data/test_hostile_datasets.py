"""Minari folders and HDF5 files that are damaged, edited or say too little (issue 25,
families 7 and 8): refused in one line naming the file and field, or, where the data are
usable but cannot be checked, `validate` says so plainly."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from doctor_rl.cli import app
from doctor_rl.data import minari_io
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.loaders import load, load_hdf5, save_hdf5
from doctor_rl.data.validate import DatasetError

BUILT = "doctor-rl/maze2d-umaze-v0"  # the task's own id: sizes are known from it


@pytest.fixture()
def built(minari_root: Path, tiny_maze: EpisodeDataset) -> Path:
    """The tiny umaze data written as our build writes it (content hash recorded)."""
    return minari_io.write_minari_dataset(
        tiny_maze, BUILT, {"content_hash": tiny_maze.content_hash()}, description="test"
    )


def _metadata(change: Callable[[dict], None]) -> Callable[[Path], None]:
    def edit(folder: Path) -> None:
        path = folder / "data" / "metadata.json"
        metadata = json.loads(path.read_text())
        change(metadata)
        path.write_text(json.dumps(metadata))

    return edit


def _episode_0(change: Callable[[h5py.Group], None]) -> Callable[[Path], None]:
    def edit(folder: Path) -> None:
        with h5py.File(folder / "data" / "main_data.hdf5", "a") as file:
            change(file["episode_0"])

    return edit


def _edit_rewards(group: h5py.Group) -> None:
    rewards = group["rewards"][()]
    rewards[0] += 1.0
    del group["rewards"]
    group["rewards"] = rewards


def _replace(key: str, by: Callable[[h5py.Group], None]) -> Callable[[h5py.Group], None]:
    def change(group: h5py.Group) -> None:
        del group[key]
        by(group)

    return change


MINARI_CASES: dict[str, tuple[Callable[[Path], None], str]] = {
    "arrow format without pyarrow": (
        _metadata(lambda m: m.update(data_format="arrow")),
        r"field 'data_format'.*needs pyarrow",
    ),
    "unknown format": (
        _metadata(lambda m: m.update(data_format="pickle")),
        r"field 'data_format'.*is in format 'pickle'; Minari stores hdf5 or arrow",
    ),
    "fewer episodes declared than stored": (
        _metadata(lambda m: m.update(total_episodes=2)),
        r"field 'total_episodes'.*says 2 episodes, the data file stores",
    ),
    "more episodes declared than stored": (
        _metadata(lambda m: m.update(total_episodes=10**6)),
        r"says 1000000 episodes",
    ),
    "episode count not a number": (
        _metadata(lambda m: m.update(total_episodes="many")),
        r"total_episodes.*must be a non-negative integer",
    ),
    "step count wrong": (
        _metadata(lambda m: m.update(total_steps=5)),
        r"field 'total_steps'.*metadata says 5 steps",
    ),
    "data edited after the build": (
        _episode_0(_edit_rewards),
        r"field 'content_hash'.*differs from the recorded",
    ),
    "build record not an object": (
        _metadata(lambda m: m.update(doctor_rl="a string")),
        r"field 'doctor_rl'.*must be an object",
    ),
    "a group where an array belongs": (
        _episode_0(_replace("rewards", lambda g: g.create_group("rewards"))),
        "Minari refused its layout",
    ),
    "a dangling link": (
        _episode_0(_replace("actions", lambda g: g.__setitem__("actions", h5py.SoftLink("/x")))),
        "cannot be read",
    ),
}


@pytest.mark.parametrize("case", sorted(MINARI_CASES))
def test_a_bad_minari_folder_is_refused_naming_it(built: Path, case: str) -> None:
    damage, message = MINARI_CASES[case]
    damage(built)
    with pytest.raises(DatasetError, match=message) as refused:
        load(BUILT)
    assert BUILT in str(refused.value)
    result = CliRunner().invoke(app, ["data", "validate", BUILT])
    assert result.exit_code == 2
    assert len(result.stderr.strip().splitlines()) == 1


def test_hdf5_dangling_links_name_the_file_and_field(
    tmp_path: Path, tiny_maze: EpisodeDataset
) -> None:
    for link in (h5py.SoftLink("/nowhere"), h5py.ExternalLink(str(tmp_path / "gone.h5"), "/x")):
        path = save_hdf5(tiny_maze, tmp_path / "d.hdf5")
        with h5py.File(path, "a") as file:
            del file["actions"]
            file["actions"] = link
        with pytest.raises(
            DatasetError, match=rf"{path} \[field 'actions'\]: is a link to nothing"
        ):
            load_hdf5(path)


def test_hdf5_declaring_more_than_memory_is_refused_before_reading(tmp_path: Path) -> None:
    """A header declaring 1e12 rows ended in a MemoryError (or, consistent, would have
    tried to read terabytes)."""
    path = tmp_path / "huge.hdf5"
    rows = 10**11
    with h5py.File(path, "w") as file:
        for key, shape, dtype in (
            ("observations", (rows, 4), "f4"),
            ("actions", (rows, 2), "f4"),
            ("rewards", (rows,), "f4"),
            ("terminals", (rows,), "?"),
            ("timeouts", (rows,), "?"),
        ):
            file.create_dataset(key, shape=shape, dtype=dtype, chunks=True)
    with pytest.raises(DatasetError, match=r"declares \d+\.\d GiB of arrays, more than"):
        load_hdf5(path)
    with h5py.File(path, "a") as file:
        del file["rewards"]
        file["rewards"] = np.zeros(3, np.float32)
    with pytest.raises(DatasetError, match=r"field 'observations'.*declares 100000000000 rows"):
        load_hdf5(path)


def test_validate_says_whether_it_checked_sizes(
    tmp_path: Path, built: Path, tiny_maze: EpisodeDataset
) -> None:
    path = save_hdf5(tiny_maze, tmp_path / "d.hdf5")
    bare = CliRunner().invoke(app, ["data", "validate", str(path)])
    assert bare.exit_code == 0
    assert "sizes NOT checked (observation 4, action 2)" in bare.stdout
    assert "pass --task NAME" in bare.stdout and "maze2d-umaze" in bare.stdout
    assert "no hash recorded" in bare.stdout
    odd = tmp_path / "odd.hdf5"
    shutil.copy(path, odd)
    with h5py.File(odd, "a") as file:
        for key in ("observations", "next_observations"):
            wider = np.concatenate([file[key][()], np.zeros((tiny_maze.num_steps, 3))], axis=1)
            del file[key]
            file[key] = wider.astype(np.float32)
    assert (
        "No known task has them" in CliRunner().invoke(app, ["data", "validate", str(odd)]).stdout
    )
    named = CliRunner().invoke(app, ["data", "validate", BUILT])
    assert named.exit_code == 0, named.output
    assert "sizes match maze2d-umaze's environment PointMaze_UMaze-v3" in named.stdout
    assert "matches the hash recorded at build" in named.stdout
    # The build's id says which task it is for; --task still overrides it.
    assert (
        CliRunner().invoke(app, ["data", "validate", BUILT, "--task", "hopper-medium"]).exit_code
        == 2
    )


def test_a_path_too_long_is_one_line(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["data", "validate", str(tmp_path / ("a" * 300 + ".hdf5"))])
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and len(result.stderr.strip().splitlines()) == 1
