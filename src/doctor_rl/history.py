"""What every return-conditioned policy here (DT, MTM, Doctor) keeps for E environments
stepped in lockstep: the last K steps, the window built from them, and the return token,
updated and kept in the range the model was trained on (docs/method.md, "The return
token")."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from doctor_rl.data.normalization import Normalization


class ReturnConditionedHistory:
    """What every return-conditioned policy here keeps for E environments stepped in
    lockstep: the last K states, actions and target returns, the window built from
    them (current step at position ``p = min(t, K − 1)``), and the target update
    ``R ← (R − r) / γ`` (DT's ``R − r`` when γ = 1), kept inside
    ``ReturnToken.bounds`` (:mod:`doctor_rl.data.return_token`) — the same token for DT,
    MTM and Doctor.

    Why the bound: the token must stay in the range the model was trained on for a
    whole episode. Without it, an agent that earns more than asked drives the token
    below anything in the data (γ = 1), and with γ < 1 every error is multiplied by
    1/γ per step (×23,000 over 1000 steps at 0.99). Setting ``token_bounds = None``
    turns it off (the control of ``benchmarks/diagnostics/return_token.py``)."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        context: int,
        normalization: Normalization,
        discount: float,
        target_returns: np.ndarray,
    ):
        self.obs_dim, self.act_dim, self.context = obs_dim, act_dim, context
        self.norm = normalization
        self.token = normalization.token
        self.discount = discount
        self.num_envs = int(np.asarray(target_returns).shape[0])
        self.initial_targets = np.asarray(target_returns, dtype=np.float64).copy()
        self.token_bounds = self.token.bounds(self.initial_targets)
        self.reset()

    def reset(self) -> None:
        self.t = 0
        self.states: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.targets: list[np.ndarray] = [self.initial_targets.copy()]
        self.last_q = np.zeros(self.num_envs)
        self.last_candidates: dict[str, np.ndarray] = {}

    @property
    def current_targets(self) -> np.ndarray:
        return self.targets[-1]

    def _record_state(self, observations: np.ndarray) -> None:
        self.states.append(np.asarray(observations, dtype=np.float32).reshape(self.num_envs, -1))

    def _record_action(self, actions: np.ndarray) -> None:
        self.actions.append(actions.astype(np.float32))

    def _fed_timesteps(self, steps: np.ndarray | int) -> np.ndarray:
        """The timestep the model is fed for step(s) ``steps``: clamped to the data's
        longest episode (later ones were never trained)."""
        return np.minimum(steps, self.norm.max_timestep)

    def window(
        self, device: torch.device | str = "cpu"
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, int]:
        """(returns, normalised states, actions, timesteps) windows (E, K, ·) and p."""
        k, e = self.context, self.num_envs
        p = min(self.t, k - 1)
        first = self.t - p
        states = np.zeros((e, k, self.obs_dim), dtype=np.float32)
        actions = np.zeros((e, k, self.act_dim), dtype=np.float32)
        returns = np.zeros((e, k), dtype=np.float32)
        # The histories keep only the last K entries: index them from the end.
        states[:, : p + 1] = np.stack(self.states[-(p + 1) :], axis=1)
        if p:
            actions[:, :p] = np.stack(self.actions[-p:], axis=1)
        returns[:, : p + 1] = self.token.scaled(np.stack(self.targets[-(p + 1) :], axis=1))
        timesteps = np.zeros((e, k), dtype=np.int64)
        timesteps[:, : p + 1] = self._fed_timesteps(np.arange(first, self.t + 1))
        valid = torch.zeros(e, k, 1)
        valid[:, : p + 1] = 1.0
        normed = self.norm.states(torch.from_numpy(states)) * valid
        return (
            torch.from_numpy(returns).to(device),
            normed.to(device),
            torch.from_numpy(actions).to(device),
            torch.from_numpy(timesteps).to(device),
            p,
        )

    def settings(self) -> dict[str, Any] | None:
        """What an evaluation records of how this policy chooses (the double check's
        config); None for a policy that acts on its return token alone."""
        return None

    def act(self, observations: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        """Actions (E, act_dim); ``active``: the environments still running (a policy may
        skip the others' work; their actions are not used)."""
        raise NotImplementedError

    def observe(self, rewards: np.ndarray) -> None:
        """The rewards of the step just taken: advance the target returns."""
        updated = (self.current_targets - np.asarray(rewards, dtype=np.float64)) / self.discount
        if self.token_bounds is not None:
            # The bound is on the token as the model is fed it, at the timestep the
            # window will give this target (the return-to-go itself, or the average token).
            updated = self.token.clip(updated, self._fed_timesteps(self.t + 1), self.token_bounds)
        self.targets.append(updated)
        self.t += 1
        keep = self.context  # only the last K steps are ever looked at
        if len(self.states) > keep:
            self.states, self.actions, self.targets = (
                self.states[-keep:],
                self.actions[-keep:],
                self.targets[-keep - 1 :],
            )


class Policy:
    """One environment, for every method: ``policy.act(obs)`` → action,
    ``policy.observe(reward)`` after the step (the skill dial: the target return is set
    when the policy is made, ``Agent.policy(target_return=…)``)."""

    def __init__(self, batched: ReturnConditionedHistory):
        self._batched = batched

    def reset(self) -> None:
        self._batched.reset()

    def act(self, observation: np.ndarray) -> np.ndarray:
        action: np.ndarray = self._batched.act(np.asarray(observation)[None])[0]
        return action

    def observe(self, reward: float) -> None:
        self._batched.observe(np.array([reward]))

    @property
    def target_return(self) -> float:
        """The return still asked for (return units)."""
        return float(self._batched.current_targets[0])

    @property
    def last_value(self) -> float | None:
        """q of the last action taken (return units); None for a method that acts on its
        return token alone (no value computed)."""
        value = float(self._batched.last_q[0])
        return None if self._batched.settings() is None or not np.isfinite(value) else value
