"""The return token stays in the range the model was trained on, over a full episode.

A real Gymnasium env with 1000-step episodes that never terminate (HalfCheetah-v5),
tiny data from it, a tiny model of each return-conditioned method, and one whole
episode: the token R_t (updated R ← (R − r)/γ) must stay in ``[min, max(max, R_0)]`` of
the training data's return-to-go (docs/method.md, "The return token").
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

import doctor_rl
from doctor_rl.agent import Agent
from doctor_rl.core.records import RecordError
from doctor_rl.data.dataset import Episode, EpisodeDataset
from doctor_rl.data.locomotion import collect
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.envs import make_env
from doctor_rl.evaluate import return_token_record
from doctor_rl.history import ReturnConditionedHistory
from doctor_rl.methods import preset
from doctor_rl.train import Trainer

TASK = "halfcheetah-medium"


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    """Tiny models step fastest on one thread (and do not fight a second process)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def cheetah() -> EpisodeDataset:
    """Three whole 1000-step episodes of random actions."""
    episodes = collect(None, "HalfCheetah-v5", 3000, seed=3, num_envs=3)
    return EpisodeDataset.from_episodes(episodes, source="test: HalfCheetah-v5 random")


def _episode_tokens(policy: ReturnConditionedHistory, seed: int) -> np.ndarray:
    """The return tokens (E,) after every step of one whole episode per environment,
    the E environments stepped in lockstep: (1001, E), return units."""
    task = doctor_rl.tasks.get_task(TASK)
    envs = [make_env(task) for _ in range(policy.num_envs)]
    obs = np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(envs)])
    tokens = [policy.current_targets.copy()]
    ended = np.zeros(len(envs), dtype=bool)
    for _ in range(1000):
        actions = policy.act(obs)
        rewards = np.zeros(len(envs))
        for i, env in enumerate(envs):
            obs[i], rewards[i], terminated, truncated, _ = env.step(actions[i])
            ended[i] = terminated or truncated
        policy.observe(rewards)
        tokens.append(policy.current_targets.copy())
        if ended.any():
            break
    for env in envs:
        env.close()
    assert len(tokens) == 1001 and ended.all()  # full 1000-step episodes, no termination
    return np.array(tokens)


def _trained(cheetah: EpisodeDataset, run: Path, method: str, discount: float) -> Agent:
    config = preset("tiny", task=TASK, method=method, discount=discount)  # type: ignore[arg-type]
    Trainer(config, run, dataset=cheetah, progress=False).train()
    return doctor_rl.load(run)


@pytest.mark.parametrize(
    ("method", "discount"), [("doctor", 1.0), ("mtm", 1.0), ("dt", 1.0), ("doctor", 0.99)]
)
def test_token_stays_in_the_trained_range_over_a_full_episode(
    cheetah: EpisodeDataset, tmp_path: Path, method: str, discount: float
) -> None:
    agent = _trained(cheetah, tmp_path / "run", method, discount)
    data_tokens = cheetah.returns_to_go(discount)
    low, high = float(data_tokens.min()), float(data_tokens.max())
    scale = agent.normalization.return_scale
    # the data's best episode return, and a target above anything in the data
    targets = np.array([float(cheetah.episode_returns(discount).max()), high + 100.0])
    check = DoubleCheckConfig(num_candidates=4, return_window=20.0)
    scaled = _episode_tokens(agent.batched_policy(targets, check, seed=0), seed=1) / scale
    top = np.maximum(high, targets)
    assert (scaled.min(axis=0) >= low / scale - 1e-9).all()
    assert (scaled.max(axis=0) <= top / scale + 1e-9).all()
    # ... and the bound is the one the result files record
    record = return_token_record(agent.normalization, discount)
    assert record["discount"] == discount and record["bounded"]
    assert (record["low"], record["high"]) == pytest.approx((low, high), rel=1e-5)


def test_without_the_bound_the_token_leaves_the_trained_range(
    cheetah: EpisodeDataset, tmp_path: Path
) -> None:
    """The safeguard is what keeps the token in range: with it off, the same kind of
    episode runs the token far out (at γ = 0.99 an error grows by 1/γ every step)."""
    agent = _trained(cheetah, tmp_path / "run", "dt", 0.99)
    data_tokens = cheetah.returns_to_go(0.99)
    policy = agent.batched_policy(np.array([float(cheetah.episode_returns(0.99).max())]))
    policy.token_bounds = None
    tokens = _episode_tokens(policy, seed=1)
    spread = float(data_tokens.max() - data_tokens.min())
    assert np.abs(tokens - data_tokens.mean()).max() > 10 * spread


def test_the_average_token_of_a_steady_pace_is_constant() -> None:
    """``model.return_token = "average"`` feeds ``R_t · H / (H − t)``: an episode that
    earns the same reward every step of an H-step horizon has one token throughout (its
    return R_0), where its return-to-go falls from R_0 to the last reward."""
    from doctor_rl.data.normalization import Normalization, token_factor

    steps = 1000
    episode = Episode(
        observations=np.random.default_rng(0).normal(size=(steps, 17)).astype(np.float32),
        actions=np.zeros((steps, 6), dtype=np.float32),
        rewards=np.full(steps, 2.5, dtype=np.float32),
        terminations=np.zeros(steps, dtype=bool),
        truncations=np.arange(steps) == steps - 1,
        final_observation=None,
    )
    data = EpisodeDataset.from_episodes([episode], source="test: steady pace")
    rtg = data.returns_to_go(1.0)
    tokens = rtg * token_factor(np.arange(steps), steps)
    np.testing.assert_allclose(tokens, 2.5 * steps, rtol=1e-5)
    assert rtg[0] == pytest.approx(2500.0) and rtg[-1] == pytest.approx(2.5)
    average = Normalization.from_dataset(data, 1.0, 1e-3, token_horizon=steps)
    assert (average.return_token_min, average.return_token_max) == pytest.approx((2500, 2500))
    plain = Normalization.from_dataset(data, 1.0, 1e-3)
    assert (plain.return_token_min, plain.return_token_max) == pytest.approx((2.5, 2500))


@pytest.mark.parametrize("method", ["mtm", "dt"])
def test_the_average_token_stays_in_its_trained_range_over_a_full_episode(
    cheetah: EpisodeDataset, tmp_path: Path, method: str
) -> None:
    from doctor_rl.data.normalization import token_factor

    config = preset("tiny", task=TASK, method=method, model={"return_token": "average"}, steps=30)  # type: ignore[arg-type]
    Trainer(config, tmp_path / "run", dataset=cheetah, progress=False).train()
    agent = doctor_rl.load(tmp_path / "run")
    horizon = agent.config.model.max_timestep
    assert agent.normalization.return_token_horizon == horizon
    timesteps = np.concatenate([np.arange(n) for n in cheetah.episode_lengths])
    data_tokens = cheetah.returns_to_go(1.0) * token_factor(timesteps, horizon)
    low, high = float(data_tokens.min()), float(data_tokens.max())
    assert (agent.normalization.return_token_min, agent.normalization.return_token_max) == (
        pytest.approx((low, high), rel=1e-5)
    )
    targets = np.array([float(cheetah.episode_returns(1.0).max()), high + 100.0])
    rtg = _episode_tokens(agent.batched_policy(targets, seed=0), seed=1)  # (1001, E)
    fed_at = np.minimum(np.arange(len(rtg)), agent.normalization.max_timestep)[:, None]
    fed = rtg * token_factor(fed_at, horizon)
    assert (fed.min(axis=0) >= low - 1e-6 * high).all()
    assert (fed.max(axis=0) <= np.maximum(high, targets) * (1 + 1e-6)).all()
    assert "average" in return_token_record(agent.normalization, 1.0)["token"]
    # config.json and normalization.json must agree on the token
    path = tmp_path / "run" / "normalization.json"
    record = json.loads(path.read_text())
    record["return_token_horizon"] = None
    path.write_text(json.dumps(record))
    with pytest.raises(RecordError, match="return_token_horizon is None"):
        doctor_rl.load(tmp_path / "run")
