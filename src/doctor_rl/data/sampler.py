"""Window sampling for training (paper D.1, METHOD.md §2).

Two-step sampling, as DT's sampler does it: pick a trajectory with probability
proportional to its length (a uniformly drawn step of the data, then its episode),
then a window of ``window`` consecutive steps uniformly inside it. Windows never
cross an episode boundary; an episode shorter than the window (or, with
``partial_windows``, a window that runs past the episode's end) is padded with zeros
and ``mask`` is False there.
Batches are float32 / int64 / bool numpy arrays, ready for ``torch.from_numpy``:
``observations, actions, rewards, returns_to_go, terminations, timesteps, mask,
episode_index``; and for the TD target of an n-step ``lookahead`` (doctor_rl.doctor.value): the
window shifted by n steps (``next_observations, next_actions, next_returns_to_go,
next_timesteps``, each (B, K, …), valid where ``next_mask``), and per position j the data's
discounted reward sum over steps j … j + n − 1 of its episode (``ahead_rewards``) and
whether an episode end (``ahead_episode_ends``) or a termination
(``ahead_terminations``) lies among them. These take no random numbers, so the windows a
seed draws are the same for every lookahead.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from doctor_rl.data.dataset import EpisodeDataset

Batch = dict[str, NDArray[Any]]


class WindowSampler:
    def __init__(
        self,
        dataset: EpisodeDataset,
        window: int,
        seed: int,
        return_discount: float = 1.0,
        partial_windows: bool = False,
        rng: np.random.Generator | None = None,
        lookahead: int = 1,
    ):
        """``partial_windows``: let windows start at any step, padding past the episode's
        end, so the last steps of long episodes are sampled as often as the others.
        ``rng``: draw from this generator instead of one seeded by ``seed`` (a growing
        replay buffer keeps one stream across the samplers it builds). ``lookahead``: the
        n of the window shifted by n steps and of the reward sums (TrainConfig.td_steps)."""
        if window < 1:
            raise ValueError(f"window must be at least 1, got {window}")
        if lookahead < 1:
            raise ValueError(f"lookahead must be at least 1, got {lookahead}")
        self.lookahead = lookahead
        self.dataset = dataset
        self.window = window
        self.partial_windows = partial_windows
        self.return_discount = return_discount
        self.returns_to_go = dataset.returns_to_go(return_discount)
        self._starts = dataset.episode_starts[:-1]
        self._lengths = dataset.episode_lengths
        self._ends = dataset.episode_starts[1:]  # episode i holds steps [ends[i−1], ends[i])
        # Step index inside its episode: the absolute timestep token (DT-style).
        self._timesteps = dataset.timesteps.astype(np.int64)
        self.rng = rng if rng is not None else np.random.default_rng(seed)

    def sample(self, batch_size: int) -> Batch:
        ds, k = self.dataset, self.window
        # A step drawn uniformly lies in episode i with probability length_i / num_steps.
        steps = self.rng.integers(ds.num_steps, size=batch_size)
        episodes = np.searchsorted(self._ends, steps, side="right")
        lengths = self._lengths[episodes]
        last_start = lengths - 1 if self.partial_windows else np.maximum(lengths - k, 0)
        offsets = (self.rng.random(batch_size) * (last_start + 1)).astype(np.int64)
        # The window's K steps and the n after them: the window shifted by n steps is
        # positions n … n + K − 1, whose last position is the view the double check reads
        # q from; the reward sums of the n-step targets run over positions 0 … K + n − 2.
        n = self.lookahead
        position = offsets[:, None] + np.arange(k + n)[None, :]  # step inside the episode
        valid = position < lengths[:, None]
        index = self._starts[episodes][:, None] + np.minimum(position, lengths[:, None] - 1)
        mask, here = np.ascontiguousarray(valid[:, :k]), index[:, :k]
        chain, chain_valid = index[:, : k + n - 1], valid[:, : k + n - 1]
        rewards = np.where(chain_valid, ds.rewards[chain], 0).astype(np.float64)
        weights = self.return_discount ** np.arange(n, dtype=np.float64)
        batch: Batch = {
            "terminations": ds.terminations[here] & mask,
            "episode_ends": (ds.terminations[here] | ds.truncations[here]) & mask,
            "rewards": np.where(mask, ds.rewards[here], 0).astype(ds.rewards.dtype),
            "mask": mask,
            "next_mask": np.ascontiguousarray(valid[:, n : n + k]),
            "ahead_rewards": (_runs(rewards, n) @ weights).astype(ds.rewards.dtype),
            "episode_index": episodes.astype(np.int64),
        }
        for key, flags in (
            ("ahead_terminations", ds.terminations[chain]),
            ("ahead_episode_ends", ds.terminations[chain] | ds.truncations[chain]),
        ):
            batch[key] = _runs(flags & chain_valid, n).any(axis=-1) & mask
        columns = np.r_[0:k, n : n + k]
        taken_valid = valid[:, columns]
        for key, values in (
            ("observations", ds.observations),
            ("actions", ds.actions),
            ("returns_to_go", self.returns_to_go),
            ("timesteps", self._timesteps),
        ):
            taken = values[index[:, columns]]
            taken[~taken_valid] = 0
            batch[key] = np.ascontiguousarray(taken[:, :k])
            batch[f"next_{key}"] = np.ascontiguousarray(taken[:, k:])
        return batch

    def state_dict(self) -> dict[str, Any]:
        """The RNG state, JSON-serialisable, for bit-identical resume."""
        return dict(self.rng.bit_generator.state)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state


def _runs(x: NDArray[Any], n: int) -> NDArray[Any]:
    """(B, K + n − 1, …) → (B, K, n, …): the n consecutive entries from each position."""
    return np.moveaxis(np.lib.stride_tricks.sliding_window_view(x, n, axis=1), -1, 2)
