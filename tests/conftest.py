from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from doctor_rl.data.dataset import EpisodeDataset


@pytest.fixture()
def minari_root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """An empty Minari folder for one test."""
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    yield root


@pytest.fixture(scope="session")
def tiny_maze() -> EpisodeDataset:
    """3000 real steps of the Maze2D umaze recipe (built once per test session)."""
    from doctor_rl.data.maze2d import build_maze2d

    return build_maze2d("maze2d-umaze", steps=3000, seed=0, progress=False)
