"""Hand-made datasets for tests."""

from __future__ import annotations

import numpy as np

from doctor_rl.data.dataset import Episode, EpisodeDataset


def make_dataset(
    lengths: list[int],
    seed: int = 0,
    obs_dim: int = 3,
    act_dim: int = 2,
    terminated: list[bool] | None = None,
) -> EpisodeDataset:
    """Random episodes of the given lengths; the last step of each is a timeout, or a
    termination where ``terminated`` says so."""
    rng = np.random.default_rng(seed)
    episodes = []
    for i, length in enumerate(lengths):
        ends = np.zeros(length, dtype=bool)
        ends[-1] = True
        terminal = terminated is not None and terminated[i]
        truncations = ends & (not terminal)
        episodes.append(
            Episode(
                observations=rng.normal(size=(length, obs_dim)).astype(np.float32),
                actions=rng.uniform(-1, 1, size=(length, act_dim)).astype(np.float32),
                rewards=rng.normal(size=length).astype(np.float32),
                terminations=ends & terminal,
                truncations=truncations,
                final_observation=rng.normal(size=obs_dim).astype(np.float32),
            )
        )
    return EpisodeDataset.from_episodes(episodes, source="test")
