"""Behaviour recipes: one visible place per robot for its online agent's
hyper-parameters, and where its checkpoints live."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

Algorithm = Literal["ppo", "sac"]


ROBOTS = ("hopper", "walker2d", "halfcheetah")


@dataclass(frozen=True)
class BehaviourRecipe:
    """How one robot's behaviour agent is trained (Stable-Baselines3 arguments)."""

    robot: str
    env_id: str
    algorithm: Algorithm
    total_timesteps: int  # rounded up to whole chunks
    checkpoint_every: int  # env steps per chunk; PPO: a multiple of n_steps · n_envs
    n_envs: int
    normalize: bool  # VecNormalize (observations and rewards) during training
    net_arch: tuple[int, ...]
    hyperparameters: Mapping[str, Any] = field(default_factory=dict)
    policy_kwargs: Mapping[str, Any] = field(default_factory=dict)
    eval_episodes: int = 10
    source: str = ""

    @property
    def num_chunks(self) -> int:
        return -(-self.total_timesteps // self.checkpoint_every)

    def with_budget(
        self, total_timesteps: int | None = None, checkpoint_every: int | None = None
    ) -> BehaviourRecipe:
        """The same recipe with a smaller (or larger) budget, for quick runs and tests."""
        from dataclasses import replace

        every = checkpoint_every or self.checkpoint_every
        if total_timesteps is not None and checkpoint_every is None:
            every = min(every, total_timesteps)
        recipe = replace(
            self, total_timesteps=total_timesteps or self.total_timesteps, checkpoint_every=every
        )
        recipe.check()
        return recipe

    def check(self) -> None:
        if self.algorithm == "ppo":
            rollout = int(self.hyperparameters["n_steps"]) * self.n_envs
            if self.checkpoint_every % rollout:
                raise ValueError(
                    f"{self.robot}: checkpoint_every ({self.checkpoint_every}) must be a "
                    f"multiple of PPO's rollout size n_steps · n_envs = {rollout}"
                )
        elif self.checkpoint_every < int(self.hyperparameters.get("learning_starts", 0)):
            raise ValueError(
                f"{self.robot}: checkpoint_every must be at least SAC's learning_starts"
            )

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["net_arch"] = list(self.net_arch)
        data["hyperparameters"] = dict(self.hyperparameters)
        data["policy_kwargs"] = dict(self.policy_kwargs)
        return data


_PPO = {
    # Stable-Baselines3's PPO defaults, with the 2048-step rollout spread over 8 envs.
    "n_steps": 256,
    "batch_size": 64,
    "n_epochs": 10,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "ent_coef": 0.0,
    "vf_coef": 0.5,
    "max_grad_norm": 0.5,
}
_PPO_SOURCE = (
    "Stable-Baselines3 PPO defaults (its MuJoCo benchmark settings) with 8 envs × 256 steps "
    "per rollout, 64×64 tanh nets and VecNormalize, as measured on the project machine "
    "(DATA.md: PPO, 8 envs, 64×64, reaches Hopper ≈1500 in ~3 min, ≈3300 in ~12 min)"
)

# One visible place for the behaviour agents' hyper-parameters.
BEHAVIOUR_RECIPES: dict[str, BehaviourRecipe] = {
    "hopper": BehaviourRecipe(
        robot="hopper",
        env_id="Hopper-v5",
        algorithm="ppo",
        total_timesteps=2_048_000,
        checkpoint_every=40_960,
        n_envs=8,
        normalize=True,
        net_arch=(64, 64),
        hyperparameters=_PPO,
        source=_PPO_SOURCE,
    ),
    "walker2d": BehaviourRecipe(
        robot="walker2d",
        env_id="Walker2d-v5",
        algorithm="ppo",
        total_timesteps=3_072_000,
        checkpoint_every=40_960,
        n_envs=8,
        normalize=True,
        net_arch=(64, 64),
        hyperparameters=_PPO,
        source=_PPO_SOURCE,
    ),
    "halfcheetah": BehaviourRecipe(
        robot="halfcheetah",
        env_id="HalfCheetah-v5",
        algorithm="sac",
        total_timesteps=1_000_000,
        checkpoint_every=25_000,
        n_envs=1,
        normalize=False,
        net_arch=(128, 128),
        hyperparameters={
            # rl-baselines3-zoo's HalfCheetah SAC settings, with 128×128 nets (CPU budget).
            "learning_starts": 10_000,
            "buffer_size": 1_000_000,
            "batch_size": 256,
            "learning_rate": 3e-4,
            "gamma": 0.99,
            "tau": 0.005,
            "train_freq": 1,
            "gradient_steps": 1,
        },
        source=(
            "rl-baselines3-zoo hyperparams/sac.yml (HalfCheetah) with 128×128 nets instead of "
            "256×256: PPO is weak on HalfCheetah, and 256×256 SAC runs at ~80 steps/s here"
        ),
    ),
}

# The pace of a portable build (one pinned thread) on the project machine, for the
# wall-time estimate printed before a build's first chunk; later estimates use the run's
# own chunk times. Measured 2026-12-23/24 on AMD EPYC from the checkpoints' chunk_seconds:
# Hopper PPO 40,960 steps in 33.8 s a chunk, HalfCheetah SAC 25,000 in ~500 s.
TRAIN_STEPS_PER_SECOND: dict[Algorithm, float] = {"ppo": 1200.0, "sac": 50.0}


def behaviour_root() -> Path:
    from doctor_rl.data.minari_io import datasets_root

    return datasets_root().parent / "doctor-rl-behaviour"


def behaviour_dir(robot: str, seed: int, root: Path | None = None) -> Path:
    return (root or behaviour_root()) / f"{robot}-seed{seed}"
