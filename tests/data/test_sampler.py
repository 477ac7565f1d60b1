from __future__ import annotations

import numpy as np
import pytest

from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.sampler import WindowSampler
from tests.helpers import make_dataset


@pytest.mark.parametrize("partial", [False, True])
def test_windows_stay_inside_one_episode_and_masks_match_padding(partial: bool) -> None:
    ds = make_dataset([3, 12, 1, 25, 8], seed=5)
    k = 10
    sampler = WindowSampler(ds, window=k, seed=0, partial_windows=partial)
    batch = sampler.sample(512)
    assert batch["observations"].shape == (512, k, ds.obs_dim)
    assert batch["observations"].dtype == np.float32 and batch["mask"].dtype == np.bool_
    for b in range(512):
        episode = ds.episode(int(batch["episode_index"][b]))
        valid = batch["mask"][b]
        n = int(valid.sum())
        # Valid steps are a prefix: the padding sits at the episode's end.
        assert valid[:n].all() and not valid[n:].any()
        start = int(batch["timesteps"][b, 0])
        np.testing.assert_array_equal(
            batch["observations"][b, :n], episode.observations[start : start + n]
        )
        np.testing.assert_array_equal(batch["timesteps"][b, :n], np.arange(start, start + n))
        assert n == min(k, len(episode) - start)
        if not partial:
            assert n == min(k, len(episode))
        assert (batch["observations"][b, n:] == 0).all() and (
            batch["returns_to_go"][b, n:] == 0
        ).all()


def test_returns_to_go_in_windows(tiny_maze: EpisodeDataset) -> None:
    sampler = WindowSampler(tiny_maze, window=10, seed=1, return_discount=0.99)
    batch = sampler.sample(64)
    rtg = tiny_maze.returns_to_go(0.99)
    for b in range(64):
        lo = tiny_maze.episode_starts[batch["episode_index"][b]] + batch["timesteps"][b, 0]
        n = int(batch["mask"][b].sum())
        np.testing.assert_array_equal(batch["returns_to_go"][b, :n], rtg[lo : lo + n])


def test_trajectories_are_drawn_in_proportion_to_their_length() -> None:
    """DT's two-step sampling: P(episode) = length / steps (paper D.1, METHOD.md §2)."""
    lengths = [3, 50, 10, 137]
    ds = make_dataset(lengths, seed=0)
    draws = 40_000
    counts = np.bincount(
        WindowSampler(ds, window=4, seed=2).sample(draws)["episode_index"], minlength=4
    )
    expected = np.array(lengths) / sum(lengths) * draws
    # a χ² test at a fixed seed: 3 degrees of freedom, 0.999 quantile 16.3
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert chi2 < 16.3
    # the shortest episode is ~1.5% of the draws, not the 25% a uniform pick gives
    assert counts[0] / draws < 0.03


def test_seeded_and_resumable() -> None:
    ds = make_dataset([7, 9, 30], seed=1)
    a = WindowSampler(ds, window=5, seed=11)
    b = WindowSampler(ds, window=5, seed=11)
    np.testing.assert_array_equal(a.sample(8)["observations"], b.sample(8)["observations"])
    state = a.state_dict()
    first = a.sample(8)
    resumed = WindowSampler(ds, window=5, seed=999)
    resumed.load_state_dict(state)
    np.testing.assert_array_equal(resumed.sample(8)["observations"], first["observations"])
