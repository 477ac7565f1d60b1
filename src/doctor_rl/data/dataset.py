"""The episode container every other part of doctor-rl reads.

Episodes are stored flat (all steps of all episodes concatenated) with an offset
array, so that millions of steps cost one array per field and window sampling
is index arithmetic. Only numpy is needed here: the data layer never imports
torch or Gymnasium.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float32]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

# Field order is part of the content hash: never reorder.
_HASHED_FIELDS = (
    "observations",
    "actions",
    "rewards",
    "terminations",
    "truncations",
    "episode_starts",
)


@dataclass(frozen=True)
class Episode:
    """One episode, as views into its dataset's arrays."""

    observations: FloatArray  # (T, obs_dim)
    actions: FloatArray  # (T, act_dim)
    rewards: FloatArray  # (T,)
    terminations: BoolArray  # (T,)
    truncations: BoolArray  # (T,)
    final_observation: FloatArray | None  # (obs_dim,): the observation after the last step

    def __len__(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def total_return(self) -> float:
        return float(self.rewards.sum(dtype=np.float64))


@dataclass(frozen=True, eq=False)
class EpisodeDataset:
    """Episodes of (observation, action, reward, termination, truncation).

    ``episode_starts`` has ``num_episodes + 1`` entries: episode ``i`` is the
    step range ``episode_starts[i]:episode_starts[i + 1]``. ``final_observations``
    (optional) holds the observation reached after each episode's last step, which
    Minari stores and D4RL's ``next_observations`` provides.

    Construct through :meth:`from_episodes` or :func:`doctor_rl.data.validate.validated`;
    the constructor only checks that shapes are consistent.
    """

    observations: FloatArray
    actions: FloatArray
    rewards: FloatArray
    terminations: BoolArray
    truncations: BoolArray
    episode_starts: IntArray
    final_observations: FloatArray | None = None
    source: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.rewards.shape[0]
        for name in ("observations", "actions", "terminations", "truncations"):
            if getattr(self, name).shape[0] != n:
                raise ValueError(f"{name} has {getattr(self, name).shape[0]} rows, rewards has {n}")
        starts = self.episode_starts
        if starts.ndim != 1 or starts.shape[0] < 1 or starts[0] != 0 or starts[-1] != n:
            raise ValueError("episode_starts must run from 0 to the number of steps")
        if np.any(np.diff(starts) <= 0):
            raise ValueError("every episode must have at least one step")
        if self.final_observations is not None and self.final_observations.shape != (
            self.num_episodes,
            self.obs_dim,
        ):
            raise ValueError("final_observations must have one row per episode")

    # ------------------------------------------------------------------ building
    @classmethod
    def from_episodes(
        cls,
        episodes: Sequence[Episode],
        source: str = "",
        metadata: dict[str, Any] | None = None,
    ) -> EpisodeDataset:
        if not episodes:
            raise ValueError("a dataset needs at least one episode")
        lengths = np.array([len(ep) for ep in episodes], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        finals: FloatArray | None = None
        if all(ep.final_observation is not None for ep in episodes):
            finals = np.stack([np.asarray(ep.final_observation) for ep in episodes]).astype(
                np.float32
            )
        return cls(
            observations=np.concatenate([ep.observations for ep in episodes]).astype(np.float32),
            actions=np.concatenate([ep.actions for ep in episodes]).astype(np.float32),
            rewards=np.concatenate([ep.rewards for ep in episodes]).astype(np.float32),
            terminations=np.concatenate([ep.terminations for ep in episodes]).astype(np.bool_),
            truncations=np.concatenate([ep.truncations for ep in episodes]).astype(np.bool_),
            episode_starts=starts,
            final_observations=finals,
            source=source,
            metadata=dict(metadata or {}),
        )

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, NDArray[Any]], source: str = "") -> EpisodeDataset:
        """The inverse of :meth:`arrays` (``final_observations`` optional)."""
        return cls(
            observations=arrays["observations"],
            actions=arrays["actions"],
            rewards=arrays["rewards"],
            terminations=arrays["terminations"],
            truncations=arrays["truncations"],
            episode_starts=arrays["episode_starts"],
            final_observations=arrays.get("final_observations"),
            source=source,
        )

    def arrays(self) -> dict[str, NDArray[Any]]:
        """The stored arrays by field name, for writing to a tensor or ``.npz`` file."""
        arrays: dict[str, NDArray[Any]] = {name: getattr(self, name) for name in _HASHED_FIELDS}
        if self.final_observations is not None:
            arrays["final_observations"] = self.final_observations
        return arrays

    # ------------------------------------------------------------------ sizes
    @property
    def num_episodes(self) -> int:
        return int(self.episode_starts.shape[0] - 1)

    @property
    def num_steps(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.actions.shape[1])

    @property
    def episode_lengths(self) -> IntArray:
        return np.diff(self.episode_starts)

    @property
    def timesteps(self) -> IntArray:
        """The index of every step inside its episode (0 at each episode's start)."""
        return np.arange(self.num_steps) - np.repeat(self.episode_starts[:-1], self.episode_lengths)

    @property
    def episode_ids(self) -> IntArray:
        """The episode index of every step."""
        return np.repeat(np.arange(self.num_episodes, dtype=np.int64), self.episode_lengths)

    def episode(self, index: int) -> Episode:
        if not -self.num_episodes <= index < self.num_episodes:
            raise IndexError(f"episode {index} out of range ({self.num_episodes} episodes)")
        index %= self.num_episodes
        lo, hi = int(self.episode_starts[index]), int(self.episode_starts[index + 1])
        final = None if self.final_observations is None else self.final_observations[index]
        return Episode(
            observations=self.observations[lo:hi],
            actions=self.actions[lo:hi],
            rewards=self.rewards[lo:hi],
            terminations=self.terminations[lo:hi],
            truncations=self.truncations[lo:hi],
            final_observation=final,
        )

    def episodes(self) -> list[Episode]:
        return [self.episode(i) for i in range(self.num_episodes)]

    # ------------------------------------------------------------------ returns
    def episode_returns(self, discount: float = 1.0) -> NDArray[np.float64]:
        """Return of every episode from its first step, ``Σ_t discount**t r_t``."""
        return self.returns_to_go(discount)[self.episode_starts[:-1]].astype(np.float64)

    def returns_to_go(self, discount: float = 1.0) -> FloatArray:
        """``R_t = Σ_{i≥t} discount**(i−t) r_i`` inside each episode (discount 1 allowed).

        Computed in float64 on an (episodes × max length) grid, one vector step per
        time index, so the cost is ``max_length`` numpy operations, not ``num_steps``
        Python steps.
        """
        if not 0.0 < discount <= 1.0:
            raise ValueError(f"discount must be in (0, 1], got {discount}")
        lengths = self.episode_lengths
        rewards = self.rewards.astype(np.float64)
        if discount == 1.0:
            # Suffix sum: running total at the episode's last step minus the total before t.
            running = np.cumsum(rewards)
            episode_end_totals = np.repeat(running[self.episode_starts[1:] - 1], lengths)
            return (episode_end_totals - (running - rewards)).astype(np.float32)
        num_episodes, max_len = self.num_episodes, int(lengths.max())
        position = self.timesteps
        grid = np.zeros((num_episodes, max_len + 1), dtype=np.float64)
        grid[self.episode_ids, position] = rewards
        for t in range(max_len - 1, -1, -1):
            grid[:, t] += discount * grid[:, t + 1]
        return grid[self.episode_ids, position].astype(np.float32)

    def return_stats(self, discount: float = 1.0) -> dict[str, float]:
        returns = self.episode_returns(discount)
        lengths = self.episode_lengths
        return {
            "episodes": float(self.num_episodes),
            "steps": float(self.num_steps),
            "return_min": float(returns.min()),
            "return_mean": float(returns.mean()),
            "return_max": float(returns.max()),
            "return_std": float(returns.std()),
            "length_min": float(lengths.min()),
            "length_mean": float(lengths.mean()),
            "length_max": float(lengths.max()),
            "terminated_episodes": float(self.terminations[self.episode_starts[1:] - 1].sum()),
        }

    # ------------------------------------------------------------------ identity
    def content_hash(self) -> str:
        """sha256 over the arrays (dtype, shape and bytes of each, in a fixed order).

        Two datasets with the same hash hold the same steps and episode
        boundaries; ``source`` and ``metadata`` do not enter it.
        """
        digest = hashlib.sha256()
        arrays = [(name, getattr(self, name)) for name in _HASHED_FIELDS]
        if self.final_observations is not None:
            arrays.append(("final_observations", self.final_observations))
        for name, array in arrays:
            contiguous = np.ascontiguousarray(array)
            digest.update(f"{name}:{contiguous.dtype.str}:{contiguous.shape};".encode())
            digest.update(contiguous.tobytes())
        return digest.hexdigest()

    # ------------------------------------------------------------------ filters
    def select(self, episode_indices: Sequence[int] | IntArray, note: str = "") -> EpisodeDataset:
        """A new dataset with the given episodes, in the given order."""
        indices = np.asarray(episode_indices, dtype=np.int64)
        if indices.size == 0:
            raise ValueError(f"selection leaves no episodes ({note or 'select'})")
        lengths = self.episode_lengths[indices]
        step_index = np.concatenate(
            [np.arange(self.episode_starts[i], self.episode_starts[i + 1]) for i in indices]
        )
        finals = None if self.final_observations is None else self.final_observations[indices]
        history = [*self.metadata.get("filters", []), note] if note else None
        metadata = dict(self.metadata)
        if history is not None:
            metadata["filters"] = history
        return EpisodeDataset(
            observations=self.observations[step_index],
            actions=self.actions[step_index],
            rewards=self.rewards[step_index],
            terminations=self.terminations[step_index],
            truncations=self.truncations[step_index],
            episode_starts=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            final_observations=finals,
            source=self.source,
            metadata=metadata,
        )

    def _ranked_by_return(self) -> IntArray:
        # Stable sort on the negated return: ties keep dataset order, so filters are deterministic.
        return np.argsort(-self.episode_returns(), kind="stable")

    def drop_top_fraction(self, fraction: float) -> EpisodeDataset:
        """Remove the ``fraction`` of episodes with the highest returns (paper Fig. 3)."""
        if not 0.0 <= fraction < 1.0:
            raise ValueError(f"fraction to drop must be in [0, 1), got {fraction}")
        n_drop = int(np.floor(fraction * self.num_episodes))
        keep = np.sort(self._ranked_by_return()[n_drop:])
        return self.select(keep, note=f"drop_top_fraction({fraction})")

    def keep_top_fraction(self, fraction: float) -> EpisodeDataset:
        """Keep the ``fraction`` of episodes with the highest returns (at least one)."""
        if not 0.0 < fraction <= 1.0:
            raise ValueError(f"fraction to keep must be in (0, 1], got {fraction}")
        n_keep = max(1, int(np.ceil(fraction * self.num_episodes)))
        keep = np.sort(self._ranked_by_return()[:n_keep])
        return self.select(keep, note=f"keep_top_fraction({fraction})")

    def subsample(self, num_episodes: int, seed: int) -> EpisodeDataset:
        """``num_episodes`` episodes drawn without replacement, kept in dataset order."""
        if not 0 < num_episodes <= self.num_episodes:
            raise ValueError(f"cannot subsample {num_episodes} of {self.num_episodes} episodes")
        rng = np.random.default_rng(seed)
        keep = np.sort(rng.choice(self.num_episodes, size=num_episodes, replace=False))
        return self.select(keep, note=f"subsample({num_episodes}, seed={seed})")

    @staticmethod
    def concatenate(datasets: Sequence[EpisodeDataset], source: str = "") -> EpisodeDataset:
        """All episodes of ``datasets``, in order (e.g. medium + expert)."""
        episodes = [ep for ds in datasets for ep in ds.episodes()]
        return EpisodeDataset.from_episodes(episodes, source=source)
