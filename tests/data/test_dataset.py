from __future__ import annotations

import numpy as np
import pytest

from tests.helpers import make_dataset


def brute_force_rtg(rewards: np.ndarray, discount: float) -> np.ndarray:
    return np.array(
        [
            sum(discount ** (i - t) * rewards[i] for i in range(t, len(rewards)))
            for t in range(len(rewards))
        ]
    )


@pytest.mark.parametrize("discount", [1.0, 0.99, 0.5])
def test_returns_to_go_match_brute_force(discount: float) -> None:
    ds = make_dataset([5, 1, 17, 9], seed=3)
    rtg = ds.returns_to_go(discount)
    for i in range(ds.num_episodes):
        lo, hi = ds.episode_starts[i], ds.episode_starts[i + 1]
        expected = brute_force_rtg(ds.rewards[lo:hi].astype(np.float64), discount)
        np.testing.assert_allclose(rtg[lo:hi], expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(
        ds.episode_returns(discount),
        [brute_force_rtg(ep.rewards.astype(np.float64), discount)[0] for ep in ds.episodes()],
        rtol=1e-5,
        atol=1e-5,
    )


def test_discount_out_of_range_is_rejected() -> None:
    with pytest.raises(ValueError, match="discount"):
        make_dataset([3]).returns_to_go(0.0)


def test_return_stats() -> None:
    ds = make_dataset([4, 6, 2], seed=1)
    stats = ds.return_stats()
    returns = [float(ep.rewards.sum(dtype=np.float64)) for ep in ds.episodes()]
    assert stats["episodes"] == 3 and stats["steps"] == 12
    assert stats["return_min"] == pytest.approx(min(returns))
    assert stats["return_max"] == pytest.approx(max(returns))
    assert stats["return_mean"] == pytest.approx(np.mean(returns))
    assert stats["length_max"] == 6


def test_content_hash_identifies_content() -> None:
    a, b = make_dataset([4, 5], seed=0), make_dataset([4, 5], seed=0)
    assert a.content_hash() == b.content_hash()
    assert a.content_hash() != make_dataset([4, 5], seed=1).content_hash()
    # Same steps, other episode boundary: other hash.
    moved = make_dataset([4, 5], seed=0)
    moved.episode_starts[1] = 3
    assert moved.content_hash() != a.content_hash()


def test_drop_and_keep_top_fraction() -> None:
    ds = make_dataset([3] * 10, seed=2)
    returns = ds.episode_returns()
    order = np.argsort(-returns)
    dropped = ds.drop_top_fraction(0.3)
    assert dropped.num_episodes == 7
    np.testing.assert_allclose(
        np.sort(dropped.episode_returns()), np.sort(returns[order[3:]]), rtol=1e-6
    )
    assert dropped.episode_returns().max() < returns[order[2]]
    kept = ds.keep_top_fraction(0.2)
    np.testing.assert_allclose(
        np.sort(kept.episode_returns()), np.sort(returns[order[:2]]), rtol=1e-6
    )
    assert kept.metadata["filters"] == ["keep_top_fraction(0.2)"]
    assert ds.keep_top_fraction(0.01).num_episodes == 1
    with pytest.raises(ValueError):
        ds.drop_top_fraction(1.0)


def test_subsample_is_seeded_and_keeps_whole_episodes() -> None:
    ds = make_dataset([2, 3, 4, 5, 6, 7], seed=4)
    a, b = ds.subsample(3, seed=7), ds.subsample(3, seed=7)
    assert a.content_hash() == b.content_hash()
    assert a.num_episodes == 3
    originals = {ep.observations.tobytes() for ep in ds.episodes()}
    assert all(ep.observations.tobytes() in originals for ep in a.episodes())
    with pytest.raises(ValueError):
        ds.subsample(7, seed=0)


def test_concatenate_keeps_every_episode_in_order() -> None:
    a, b = make_dataset([2, 3], seed=0), make_dataset([4], seed=1)
    both = a.concatenate([a, b])
    assert both.num_episodes == 3
    np.testing.assert_array_equal(both.episode(2).observations, b.episode(0).observations)
    np.testing.assert_array_equal(both.final_observations[:2], a.final_observations)


def test_inconsistent_boundaries_are_rejected() -> None:
    ds = make_dataset([3, 3])
    with pytest.raises(ValueError):
        type(ds)(
            observations=ds.observations,
            actions=ds.actions,
            rewards=ds.rewards,
            terminations=ds.terminations,
            truncations=ds.truncations,
            episode_starts=np.array([0, 3, 3, 6]),
        )
