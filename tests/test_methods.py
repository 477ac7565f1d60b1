"""Every registered method, through the same checks (as d3rlpy's shared algorithm tester
does): it trains, its losses are finite, an interrupted run resumes to the same weights
as an uninterrupted one, its run folder loads, and its policy acts in the real
environment. Adding a method to the registry adds it here."""

from __future__ import annotations

from pathlib import Path
from typing import get_args

import numpy as np
import pytest
import torch

import doctor_rl
from doctor_rl.config import Method, preset
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.double_check import DoubleCheckConfig
from doctor_rl.envs import make_env
from doctor_rl.methods import METHODS, get_method
from doctor_rl.tasks import get_task
from doctor_rl.train import Trainer


def test_the_registry_holds_the_configs_methods() -> None:
    assert tuple(METHODS) == get_args(Method)
    with pytest.raises(ValueError, match="doctor, mtm, dt"):
        get_method("cql")


@pytest.mark.parametrize("name", list(METHODS))
def test_method_trains_resumes_loads_and_acts(
    name: str, tiny_maze: EpisodeDataset, tmp_path: Path
) -> None:
    method = get_method(name)
    config = preset("tiny", method=name)  # type: ignore[arg-type]
    whole = Trainer(config, tmp_path / "whole", dataset=tiny_maze, progress=False)
    summary = whole.train()
    assert summary["steps"] == config.steps
    assert all(np.isfinite(v) for v in summary["final"].values())
    cut = Trainer(config, tmp_path / "cut", dataset=tiny_maze, progress=False)
    cut.train(until=config.runtime.checkpoint_every)
    resumed = Trainer(config, tmp_path / "cut", dataset=tiny_maze, progress=False)
    resumed.train(resume=True)
    for a, b in zip(
        whole.model.state_dict().values(), resumed.model.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b)
    assert (whole.target is not None) == (name != "dt")
    agent = doctor_rl.load(tmp_path / "whole")
    spec = get_task(config.task)
    policy = agent.batched_policy(np.array([10.0, 20.0]), DoubleCheckConfig(num_candidates=3))
    envs = [make_env(spec) for _ in range(2)]
    observations = np.stack([env.reset(seed=i)[0] for i, env in enumerate(envs)])
    for _ in range(3):
        actions = policy.act(observations)
        assert actions.shape == (2, spec.act_dim) and np.all(np.abs(actions) <= 1)
        steps = [env.step(a) for env, a in zip(envs, actions, strict=True)]
        observations = np.stack([s[0] for s in steps])
        policy.observe(np.array([s[1] for s in steps]))
    if method.double_check:  # only a method with a value head reports the chosen q
        assert np.isfinite(policy.last_q).all() == method.value_head
    for env in envs:
        env.close()
