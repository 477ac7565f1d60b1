"""The statistics a run normalises with, from its training data only: z-scoring of the
states and one scale for returns, rewards and values; the data's return range and the
range of its return tokens. They travel with the checkpoint (``normalization.json``)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from doctor_rl.core.records import (
    COUNT_MAX,
    RecordError,
    from_record,
    read_json_object,
    require_real,
)
from doctor_rl.data.return_token import ReturnToken
from doctor_rl.data.return_token import token_factor as token_factor

if TYPE_CHECKING:
    from torch import Tensor


@dataclass(frozen=True)
class Normalization:
    """z-scoring of states and a common scale for returns, rewards and values."""

    state_mean: list[float]
    state_std: list[float]
    return_scale: float  # returns, rewards and q are divided by this
    dataset_return_min: float  # episode returns (discounted as the tokens) of the data
    dataset_return_max: float
    dataset_return_median: float
    # Longest episode of the data, minus one: later timesteps were never trained, so
    # inference clamps to it (an unseen timestep embedding would be noise).
    max_timestep: int = 1000
    # The range of the return tokens the model was trained on (every step's token, return
    # units). Inference keeps the token in [min, max(max, R_0)]; None: a run from
    # before 0.2, whose token is not bounded.
    return_token_min: float | None = None
    return_token_max: float | None = None
    # None: the token is the return-to-go (DT's); H: the average token of horizon H
    # (:func:`token_factor`; the model's ``return_token = "average"``, H = its max_timestep).
    return_token_horizon: int | None = None
    # Mean square of the scaled per-step rewards ``(r / return_scale)²`` over the data: the
    # unit of the TD loss under ``td_normalization = "reward"`` (None: a run from before 0.4).
    reward_mean_square: float | None = None
    # Variance of the scaled return-to-go ``R_t / return_scale`` over the data's steps (in
    # the run's discount): the unit of the TD loss under ``td_normalization =
    # "return_std"``, whose TD errors are then in standard deviations of the return-to-go,
    # as the states are z-scored (None: a run from before 0.4).
    return_variance: float | None = None

    @classmethod
    def from_dataset(
        cls, dataset: Any, discount: float, std_floor: float, token_horizon: int | None = None
    ) -> Normalization:
        returns = dataset.episode_returns(discount)
        scale = float(max(np.abs(returns).max(), 1e-6))
        unit = ReturnToken(scale, token_horizon)
        tokens = unit.fed(dataset.returns_to_go(discount), dataset.timesteps)
        return cls(
            state_mean=[float(v) for v in dataset.observations.mean(axis=0)],
            state_std=[float(v) for v in np.maximum(dataset.observations.std(axis=0), std_floor)],
            return_scale=scale,
            dataset_return_min=float(returns.min()),
            dataset_return_max=float(returns.max()),
            dataset_return_median=float(np.median(returns)),
            max_timestep=int(dataset.episode_lengths.max()) - 1,
            return_token_min=float(tokens.min()),
            return_token_max=float(tokens.max()),
            return_token_horizon=token_horizon,
            reward_mean_square=float(np.mean(np.square(unit.scaled(dataset.rewards)))),
            return_variance=float(np.var(unit.scaled(dataset.returns_to_go(discount)))),
        )

    @property
    def token(self) -> ReturnToken:
        """This run's return token (:mod:`doctor_rl.data.return_token`)."""
        return ReturnToken(
            self.return_scale,
            self.return_token_horizon,
            self.return_token_min,
            self.return_token_max,
        )

    def td_loss_unit(self, normalization: str) -> float:
        """What the TD loss is divided by (``TrainConfig.td_normalization``): 1 for
        ``"none"`` (return-scale units), the variance of the scaled return-to-go for
        ``"return_std"``, the mean squared scaled reward for ``"reward"``
        (docs/method.md, "The TD scale")."""
        if normalization == "none":
            return 1.0
        field = {"return_std": "return_variance", "reward": "reward_mean_square"}[normalization]
        value = getattr(self, field)
        if value is None:
            raise ValueError(
                f"normalization.json has no {field} (a run from before 0.4): "
                "train it with td_normalization 'none'"
            )
        return max(float(value), 1e-12)

    def __post_init__(self) -> None:
        if len(self.state_mean) != len(self.state_std):
            raise ValueError(
                f"state_mean has {len(self.state_mean)} entries, state_std {len(self.state_std)}"
            )
        if not all(math.isfinite(v) for v in self.state_mean):
            raise ValueError("state_mean holds NaN or infinite values")
        if not all(math.isfinite(v) and v > 0 for v in self.state_std):
            raise ValueError("state_std must be finite and positive (states are divided by it)")
        if not (math.isfinite(self.return_scale) and self.return_scale > 0):
            raise ValueError(
                f"return_scale must be finite and positive (returns are divided by it), "
                f"got {self.return_scale!r}"
            )
        for name in ("reward_mean_square", "return_variance"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and ≥ 0, got {value!r}")
        if isinstance(self.max_timestep, bool) or not 0 <= self.max_timestep <= COUNT_MAX:
            raise ValueError(
                f"max_timestep must be at least 0 and at most {COUNT_MAX}, got {self.max_timestep}"
            )
        for name in ("dataset_return_min", "dataset_return_max", "dataset_return_median"):
            require_real(name, getattr(self, name))
        returns = (self.dataset_return_min, self.dataset_return_median, self.dataset_return_max)
        if not returns[0] <= returns[1] <= returns[2]:
            raise ValueError(
                "dataset_return_min ≤ dataset_return_median ≤ dataset_return_max must hold, "
                f"got {', '.join(str(v) for v in returns)}"
            )
        for name in ("return_token_min", "return_token_max"):
            if getattr(self, name) is not None:
                require_real(name, getattr(self, name))
        low, high = self.return_token_min, self.return_token_max
        if (low is None) != (high is None) or (low is not None and high is not None and low > high):
            raise ValueError(
                f"return_token_min ({low}) and return_token_max ({high}) must both be set, "
                "with min ≤ max, or both be null"
            )

        if self.return_token_horizon is not None and (
            isinstance(self.return_token_horizon, bool)
            or not isinstance(self.return_token_horizon, int)
            or not 1 <= self.return_token_horizon <= COUNT_MAX
        ):
            raise ValueError(
                "return_token_horizon must be a positive integer or null, "
                f"got {self.return_token_horizon!r}"
            )

    @classmethod
    def load(cls, path: Path, obs_dim: int) -> Normalization:
        """A run folder's ``normalization.json``, checked against the task's state size."""
        norm = from_record(cls, read_json_object(path), str(path))
        if len(norm.state_mean) != obs_dim:
            raise RecordError(
                f"{path}: state_mean has {len(norm.state_mean)} entries, the task's "
                f"observations have {obs_dim}"
            )
        return norm

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def states(self, states: Tensor) -> Tensor:
        import torch

        mean = torch.tensor(self.state_mean, dtype=states.dtype, device=states.device)
        std = torch.tensor(self.state_std, dtype=states.dtype, device=states.device)
        return (states - mean) / std
