"""The return token, in one place (issue 41 item 2): from a return to what a model is fed
and back, and the range it is kept in.

Four unit systems meet here, and only here:

- **return units**: what a user asks for and an environment pays (``--target-return``,
  rewards, the data's returns);
- **scaled**: return units divided by the data's best absolute return
  (``Normalization.return_scale``), the unit of the model's return tokens, rewards and q;
- **fed**: the scaled return-to-go as the model embeds it at timestep t: itself (DT's
  token, ``horizon`` None) or the average token ``R_t · H / (H − t)`` (MTM's and the
  released code's, ``horizon`` H; :func:`token_factor`);
- **bounded**: the range of fed tokens the model was trained on, which a policy keeps
  its token in over an episode (docs/method.md, "The return token").

A normalised score is turned into a return by the task (``Task.return_from_score``),
never into a token: the CLI and the API take a return or a score.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar

import numpy as np

if TYPE_CHECKING:
    from torch import Tensor

_Steps = TypeVar("_Steps", np.ndarray, "Tensor")
_Values = TypeVar("_Values", np.ndarray, "Tensor", float)


def token_factor(timesteps: _Steps, horizon: int | None) -> _Steps | float:
    """What the return-to-go ``R_t`` is multiplied by to give the return token fed at
    timestep ``t``: 1 for DT's token (``horizon`` None), ``H / (H − t)`` for the average
    token (``t`` clipped to ``[0, H − 1]``): the return still to come spread over the
    ``H − t`` steps left of an H-step horizon, the average reward-to-go of MTM and of
    the paper's released code, times H so that at t = 0 it is ``R_0`` itself. A policy
    that keeps the pace of its target sees a constant token (docs/method.md)."""
    if horizon is None:
        return 1.0
    return horizon / (horizon - timesteps.clip(0, horizon - 1))


def fed_tokens(scaled: Tensor, timesteps: Tensor, horizon: int | None) -> Tensor:
    """The tokens a model embeds (and reconstructs) from the scaled return-to-go
    ``scaled`` (B, K) at ``timesteps``: themselves, or the average token of horizon H."""
    if horizon is None:
        return scaled
    return scaled * token_factor(timesteps, horizon)


@dataclass(frozen=True)
class ReturnToken:
    """A run's return token: its scale, its horizon (None: the return-to-go) and the range
    of fed tokens its training data held (return units; None: a run from before 0.2)."""

    scale: float
    horizon: int | None = None
    low: float | None = None
    high: float | None = None

    def scaled(self, returns: _Values) -> _Values:
        """Return units → the model's (returns, rewards, candidates)."""
        return returns / self.scale

    def unscaled(self, values: _Values) -> _Values:
        """The model's units → return units (q, reconstructed returns)."""
        return values * self.scale

    def fed(self, returns: np.ndarray, timesteps: np.ndarray) -> np.ndarray:
        """Returns-to-go (return units) at ``timesteps`` as tokens of this run's kind (the
        average token's factor applied; the return-to-go token is itself)."""
        if self.horizon is None:
            return returns
        fed: np.ndarray = returns * token_factor(timesteps, self.horizon)
        return fed

    def bounds(self, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Per environment, the range its token is kept in (return units):
        ``[min, max(max, R_0)]`` of the training data's tokens (the return-to-go, or the
        average token, which at t = 0 is ``R_0`` too), so a target beyond the support
        stays as asked; None for a run that did not record the range."""
        if self.low is None or self.high is None:
            return None
        targets = np.asarray(targets, dtype=np.float64)
        return np.full(targets.shape, self.low), np.maximum(targets, self.high)

    def clip(
        self, returns: np.ndarray, timestep: np.ndarray, bounds: tuple[np.ndarray, np.ndarray]
    ) -> np.ndarray:
        """``returns`` (return units) kept inside ``bounds`` as the token is fed at
        ``timestep`` (the return-to-go itself, or the average token)."""
        factor = token_factor(timestep, self.horizon)
        clipped: np.ndarray = np.clip(returns * factor, *bounds) / factor
        return clipped
