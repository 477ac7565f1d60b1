"""Every registered method, through the same checks (as d3rlpy's shared algorithm tester
does): it trains, its losses are finite, an interrupted run resumes to the same weights
as an uninterrupted one, its run folder loads, and its policy acts in the real
environment. Adding a method to the registry adds it here."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import get_args

import numpy as np
import pytest
import torch

import doctor_rl
from doctor_rl.config import Method
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.double_check import DoubleCheckConfig
from doctor_rl.envs import make_env
from doctor_rl.methods import METHODS, get_method, preset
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


@pytest.mark.parametrize("name", sorted(METHODS))
@pytest.mark.parametrize("size", ["paper", "cpu", "tiny"])
def test_every_method_owns_its_presets(name: str, size: str) -> None:
    """``preset()`` asks the method (issue 24): each returns a config for itself, and
    overrides reach the model and runtime settings by their own names."""
    config = preset(size, task="hopper-medium-replay", method=name, threads=1, seed=3)
    assert config.method == name and config.task == "hopper-medium-replay"
    assert config.runtime.threads == 1 and config.seed == 3
    own = get_method(name).preset(size, "hopper-medium-replay")
    assert (
        dataclasses.replace(own, seed=3, runtime=dataclasses.replace(own.runtime, threads=1))
        == config
    )
    if name == "dt" and size == "paper":  # DT's own paper defaults (Chen et al. 2021)
        assert (config.context, config.batch_size, config.model.heads) == (20, 64, 1)
    else:  # the shared sizes: like for like with Doctor
        assert config.model == preset(size, method="doctor").model


def test_the_registry_names_the_d3rlpy_family_beside_ours() -> None:
    from doctor_rl.methods import ALL_METHODS, EXTERNAL, is_external

    assert ALL_METHODS == ("doctor", "mtm", "dt", "iql", "cql", "td3bc", "bc")
    assert set(EXTERNAL.values()) == {"d3rlpy"}
    assert [is_external(m) for m in ("doctor", "dt", "iql", "bc")] == [False, False, True, True]
    with pytest.raises(ValueError, match=r"method must be one of doctor, .*, bc, got 'ppo'"):
        is_external("ppo")
