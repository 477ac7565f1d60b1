"""Adroit pen / door / hammer end to end on a small random-policy dataset: registry sizes,
evaluation environments, training, evaluation and D4RL normalisation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import doctor_rl
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.locomotion import collect
from doctor_rl.data.validate import ExpectedShapes, validated
from doctor_rl.envs import make_env, register_robotics_envs
from doctor_rl.evaluate import evaluate
from doctor_rl.methods import preset
from doctor_rl.tasks import get_task
from doctor_rl.train import Trainer


@pytest.mark.parametrize("tool", ["pen", "door", "hammer"])
def test_adroit_environment_matches_the_registry(tool: str) -> None:
    task = get_task(f"{tool}-cloned")
    env = make_env(task)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (task.obs_dim,) and env.action_space.shape == (task.act_dim,)
    steps = 0
    while True:
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        steps += 1
        if terminated or truncated:
            break
    assert steps == task.max_episode_steps  # D4RL's episode length (no early termination)
    env.close()


def test_adroit_trains_and_evaluates_on_random_data(tmp_path: Path) -> None:
    task = get_task("pen-cloned")
    register_robotics_envs()
    episodes = collect(None, task.env_id, steps=400, seed=0, num_envs=2)
    flat = EpisodeDataset.from_episodes(episodes)
    data = validated(
        "random pen",
        observations=flat.observations,
        actions=flat.actions,
        rewards=flat.rewards,
        terminations=flat.terminations,
        truncations=flat.truncations,
        episode_starts=flat.episode_starts,
        final_observations=flat.final_observations,
        expected=ExpectedShapes(task.obs_dim, task.act_dim),
    )
    assert data.num_steps == 400 and data.obs_dim == 45 and data.act_dim == 24
    run = tmp_path / "run"
    Trainer(preset("tiny", task="pen-cloned"), run, dataset=data, progress=False).train()
    agent = doctor_rl.load(run)
    assert agent.config.resolved_context() == 4  # tiny preset; paper D.2 uses 12 for Adroit
    result = evaluate(agent, target_return=100.0, episodes=2, double_check=None)
    assert result.lengths.tolist() == [100, 100]
    lo, hi = task.d4rl_reference.min_score, task.d4rl_reference.max_score
    np.testing.assert_allclose(result.normalized, 100 * (result.returns - lo) / (hi - lo))
    assert result.payload["reference"]["kind"] == "d4rl"
