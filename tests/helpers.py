"""Hand-made datasets for tests."""

from __future__ import annotations

import numpy as np

from doctor_rl.data.dataset import Episode, EpisodeDataset


def make_dataset(
    lengths: list[int], seed: int = 0, obs_dim: int = 3, act_dim: int = 2
) -> EpisodeDataset:
    """Random episodes of the given lengths (the last step of each is a timeout)."""
    rng = np.random.default_rng(seed)
    episodes = []
    for length in lengths:
        truncations = np.zeros(length, dtype=bool)
        truncations[-1] = True
        episodes.append(
            Episode(
                observations=rng.normal(size=(length, obs_dim)).astype(np.float32),
                actions=rng.uniform(-1, 1, size=(length, act_dim)).astype(np.float32),
                rewards=rng.normal(size=length).astype(np.float32),
                terminations=np.zeros(length, dtype=bool),
                truncations=truncations,
                final_observation=rng.normal(size=obs_dim).astype(np.float32),
            )
        )
    return EpisodeDataset.from_episodes(episodes, source="test")
