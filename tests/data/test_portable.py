"""The portable build mode: the build runs in a child process with the numeric code paths
pinned, records that it did, and refuses to mix modes in one behaviour agent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from doctor_rl.data.build import build_dataset
from doctor_rl.data.portable import MARKER, current_mode, portable_environment


def test_a_portable_build_runs_pinned_and_says_so(minari_root: Path) -> None:
    assert os.environ.get(MARKER) is None  # the test process itself is not pinned
    assert current_mode() == {"mode": "native"}
    built = build_dataset("maze2d-umaze", steps=500, seed=3, progress=False)
    mode = built.metadata["build_mode"]
    assert mode["mode"] == "portable"
    wanted = {k: v for k, v in portable_environment().items() if k != MARKER}
    assert mode["settings"] == wanted
    # what the libraries in the child report they run
    assert mode["torch_cpu_capability"] == "DEFAULT"
    assert mode["torch_threads"] == 1
    assert mode["numpy_dispatch_on"] == []
    assert wanted["NPY_DISABLE_CPU_FEATURES"]  # NumPy's dispatch targets, all of them off
    native = build_dataset(
        "maze2d-umaze", steps=500, seed=3, progress=False, overwrite=True, mode="native"
    )
    assert native.metadata["build_mode"] == {"mode": "native"}
    # Maze2D's recipe has no torch network: both modes give the same bytes
    assert native.dataset.content_hash() == built.dataset.content_hash()


def test_a_portable_build_does_not_depend_on_the_callers_threads(
    minari_root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A tiny Hopper build (one PPO chunk, a torch network) from a caller at 2 threads
    gives the bytes a caller at 1 thread gets."""
    import torch

    budget = {"policy_steps": 2048, "checkpoint_every": 2048, "progress": False}
    hashes = []
    before = torch.get_num_threads()
    try:
        for threads in (1, 2):
            monkeypatch.setenv("OMP_NUM_THREADS", str(threads))
            torch.set_num_threads(threads)
            monkeypatch.setenv("MINARI_DATASETS_PATH", str(minari_root / f"t{threads}"))
            built = build_dataset("hopper-short-replay", **budget)  # type: ignore[arg-type]
            hashes.append(built.dataset.content_hash())
    finally:
        torch.set_num_threads(before)
    assert hashes[0] == hashes[1]


def test_a_behaviour_agent_is_not_continued_in_another_mode(minari_root: Path) -> None:
    budget = {"policy_steps": 2048, "checkpoint_every": 2048, "progress": False}
    build_dataset("hopper-short-replay", mode="native", **budget)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"trained in the native build mode.*--native"):
        build_dataset("hopper-short-replay", overwrite=True, **budget)  # type: ignore[arg-type]


def test_a_failed_portable_build_raises_the_childs_error_in_one_line(minari_root: Path) -> None:
    build_dataset("maze2d-umaze", steps=300, progress=False)
    with pytest.raises(FileExistsError, match="already exists"):
        build_dataset("maze2d-umaze", steps=300, progress=False)
    with pytest.raises(ValueError, match="mode must be one of portable, native"):
        build_dataset("maze2d-umaze", steps=300, progress=False, mode="fast")  # type: ignore[arg-type]
