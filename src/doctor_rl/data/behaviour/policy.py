"""A saved behaviour policy, and its evaluation returns."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from doctor_rl.data.behaviour.recipe import BehaviourRecipe


# ---------------------------------------------------------------------------- policies
@dataclass(frozen=True)
class BehaviourPolicy:
    """A saved behaviour policy, ready to act (stochastic by default, as in the data)."""

    recipe: BehaviourRecipe
    chunk: int
    timesteps: int
    eval_return_mean: float
    eval_return_std: float
    folder: Path
    obs_mean: np.ndarray | None
    obs_var: np.ndarray | None
    clip_obs: float
    _model: Any = field(repr=False)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        if self.obs_mean is None or self.obs_var is None:
            return obs.astype(np.float32)
        scaled: np.ndarray = (obs - self.obs_mean) / np.sqrt(self.obs_var + 1e-8)
        clipped: np.ndarray = np.clip(scaled, -self.clip_obs, self.clip_obs).astype(np.float32)
        return clipped

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        action, _ = self._model.predict(self.normalize(obs), deterministic=deterministic)
        result: np.ndarray = np.asarray(action, dtype=np.float32)
        return result

    def describe(self) -> dict[str, Any]:
        return {
            "algorithm": self.recipe.algorithm,
            "checkpoint": str(self.folder),
            "chunk": self.chunk,
            "env_steps": self.timesteps,
            "eval_return_mean": self.eval_return_mean,
            "eval_return_std": self.eval_return_std,
            "eval_episodes": self.recipe.eval_episodes,
            "actions": "sampled from the policy (stochastic), as in evaluation",
        }


def evaluate_policy_returns(
    act: Any, env_id: str, episodes: int, seed: int, deterministic: bool = False
) -> np.ndarray:
    """Undiscounted returns of ``act(obs_batch, deterministic)`` on ``episodes`` envs in
    lockstep, env ``i`` reset with seed ``seed + i``."""
    import gymnasium as gym

    envs = [gym.make(env_id) for _ in range(episodes)]
    obs = np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(envs)])
    returns = np.zeros(episodes)
    alive = np.ones(episodes, dtype=bool)
    while alive.any():
        actions = act(obs, deterministic)
        for i in np.flatnonzero(alive):
            next_obs, reward, terminated, truncated, _ = envs[i].step(actions[i])
            returns[i] += float(reward)
            obs[i] = next_obs
            if terminated or truncated:
                alive[i] = False
    for env in envs:
        env.close()
    return returns
