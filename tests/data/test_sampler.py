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


@pytest.mark.parametrize("lookahead", [1, 3, 12, 60])
def test_the_lookahead_is_the_data_n_steps_on(lookahead: int) -> None:
    """The window shifted by n steps and each position's n-step reward sum and chain
    ends, against the episodes themselves, one (window, position) at a time; the windows
    a seed draws are the same for every n."""
    ds = make_dataset([3, 12, 1, 25, 8, 40], seed=5, terminated=[True, False] * 3)
    k, gamma = 4, 0.9
    plain = WindowSampler(ds, window=k, seed=0, return_discount=gamma).sample(256)
    batch = WindowSampler(ds, window=k, seed=0, return_discount=gamma, lookahead=lookahead).sample(
        256
    )
    for key in ("observations", "actions", "returns_to_go", "rewards", "mask", "episode_index"):
        np.testing.assert_array_equal(batch[key], plain[key])
    assert batch["next_observations"].shape == batch["observations"].shape
    for b in range(256):
        episode = ds.episode(int(batch["episode_index"][b]))
        length, start = len(episode), int(batch["timesteps"][b, 0])
        ends = episode.terminations | episode.truncations
        for j in range(k):
            t = start + j
            if not batch["mask"][b, j]:
                assert not batch["ahead_episode_ends"][b, j] and batch["ahead_rewards"][b, j] == 0
                continue
            chain = range(t, min(t + lookahead, length))
            expected = sum(gamma ** (m - t) * float(episode.rewards[m]) for m in chain)
            assert batch["ahead_rewards"][b, j] == pytest.approx(expected, rel=1e-5, abs=1e-5)
            assert batch["ahead_episode_ends"][b, j] == any(ends[m] for m in chain)
            assert batch["ahead_terminations"][b, j] == any(episode.terminations[m] for m in chain)
            later = t + lookahead
            assert batch["next_mask"][b, j] == (later < length)
            if later < length:
                np.testing.assert_array_equal(
                    batch["next_observations"][b, j], episode.observations[later]
                )
                np.testing.assert_array_equal(batch["next_actions"][b, j], episode.actions[later])
                assert batch["next_timesteps"][b, j] == later
            else:
                assert (batch["next_observations"][b, j] == 0).all()


def test_one_step_lookahead_is_the_window_and_the_step_after_it() -> None:
    """n = 1: the shifted window is the window's steps 1 … K − 1 and the step after it,
    and the reward sums and chain ends are the window's own rewards and ends."""
    ds = make_dataset([3, 12, 1, 25, 8], seed=2, terminated=[False, True, False, True, False])
    batch = WindowSampler(ds, window=5, seed=3).sample(128)
    for key in ("observations", "actions", "returns_to_go", "timesteps"):
        np.testing.assert_array_equal(batch[f"next_{key}"][:, :-1], batch[key][:, 1:])
    np.testing.assert_array_equal(batch["next_mask"][:, :-1], batch["mask"][:, 1:])
    np.testing.assert_array_equal(batch["ahead_rewards"], batch["rewards"])
    np.testing.assert_array_equal(batch["ahead_episode_ends"], batch["episode_ends"])
    np.testing.assert_array_equal(batch["ahead_terminations"], batch["terminations"])


def test_a_lookahead_past_every_episode_gives_the_return_to_go() -> None:
    """n ≥ the longest episode: every chain meets its episode's end, and its reward sum
    is the return-to-go (the Monte-Carlo target)."""
    ds = make_dataset([3, 12, 25, 8], seed=4)
    batch = WindowSampler(ds, window=4, seed=0, return_discount=0.99, lookahead=25).sample(64)
    mask = batch["mask"]
    assert batch["ahead_episode_ends"][mask].all() and not batch["next_mask"].any()
    np.testing.assert_allclose(
        batch["ahead_rewards"][mask], batch["returns_to_go"][mask], rtol=1e-5, atol=1e-5
    )
    with pytest.raises(ValueError, match="lookahead"):
        WindowSampler(ds, window=4, seed=0, lookahead=0)
