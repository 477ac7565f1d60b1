"""The trajectory replay buffer and one exploration episode."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from doctor_rl.agent import Agent
from doctor_rl.data.dataset import Episode, EpisodeDataset
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.envs import make_env
from doctor_rl.evaluate import lockstep


# ---------------------------------------------------------------------- the buffer
class TrajectoryBuffer:
    """Whole episodes: the best ``top_fraction`` of the offline data, then every
    online episode in the order it was played. Nothing is evicted (the paper's 200k
    steps add about 200 episodes)."""

    def __init__(self, offline: EpisodeDataset, top_fraction: float):
        self.initial = offline.keep_top_fraction(top_fraction)
        self.online: list[Episode] = []

    def add(self, episode: Episode) -> None:
        self.online.append(episode)

    def dataset(self) -> EpisodeDataset:
        return EpisodeDataset.from_episodes(
            [*self.initial.episodes(), *self.online], source="finetune buffer"
        )

    def online_tensors(self) -> dict[str, torch.Tensor]:
        """The online episodes as flat tensors (``buffer.*`` in a checkpoint)."""
        if not self.online:
            return {}
        arrays = EpisodeDataset.from_episodes(self.online).arrays()
        return {f"buffer.{k}": torch.from_numpy(np.ascontiguousarray(v)) for k, v in arrays.items()}

    def restore_online(self, tensors: dict[str, torch.Tensor]) -> None:
        if "buffer.rewards" not in tensors:
            self.online = []
            return
        arrays = {k[len("buffer.") :]: v.numpy() for k, v in tensors.items()}
        self.online = EpisodeDataset.from_arrays(arrays).episodes()


# ---------------------------------------------------------------------- one episode
def rollout(
    agent: Agent,
    check: DoubleCheckConfig,
    target_return: float,
    env_seed: int,
    policy_seed: int,
) -> tuple[Episode, float]:
    """One whole episode of ``agent``'s double-check policy at ``target_return``;
    returns the episode and the mean q of the chosen actions."""
    env = make_env(agent.task)
    observation, _ = env.reset(seed=env_seed)
    env.action_space.seed(env_seed)
    policy = agent.batched_policy(np.array([target_return]), check, policy_seed)
    steps: dict[str, list[Any]] = {k: [] for k in ("obs", "act", "rew", "term", "trunc")}
    q_sum = 0.0
    observations = np.asarray(observation)[None].copy()
    for step in lockstep(policy, [env], observations):
        q_sum += float(policy.last_q[0])
        for key, value in zip(
            steps,
            (step.observations, step.actions, step.rewards, step.terminated, step.truncated),
            strict=True,
        ):
            steps[key].append(value[0])
    env.close()
    episode = Episode(
        observations=np.asarray(steps["obs"], dtype=np.float32),
        actions=np.asarray(steps["act"], dtype=np.float32),
        rewards=np.asarray(steps["rew"], dtype=np.float32),
        terminations=np.asarray(steps["term"], dtype=np.bool_),
        truncations=np.asarray(steps["trunc"], dtype=np.bool_),
        final_observation=np.asarray(observations[0], dtype=np.float32),
    )
    return episode, q_sum / len(episode)


def episode_seed(*parts: int) -> int:
    """A seed from several integers (run seed, episode, stream)."""
    return int(np.random.SeedSequence(list(parts)).generate_state(1)[0])
