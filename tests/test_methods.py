"""Every registered method, through the same checks (as d3rlpy's shared algorithm tester
does): it trains, its losses are finite, an interrupted run resumes to the same weights
as an uninterrupted one, its run folder loads, and its policy acts in the real
environment. Adding a method to the registry adds it here."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

import doctor_rl
from doctor_rl.config import TrainConfig
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.envs import make_env
from doctor_rl.methods import METHODS, get_method, preset
from doctor_rl.tasks import get_task
from doctor_rl.train import Trainer


def test_the_config_knows_no_method_list_of_its_own() -> None:
    """The registry is the only list of methods: the config takes any name, and the
    name is refused where the method is looked up, with the registry's names."""
    assert tuple(METHODS) == ("doctor", "mtm", "dt", "dt_check")
    assert TrainConfig(method="not-yet-registered").method == "not-yet-registered"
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
    if name in ("dt", "dt_check") and size == "paper":  # DT's paper defaults (Chen et al. 2021)
        assert (config.context, config.batch_size, config.model.heads) == (20, 64, 1)
    else:  # the shared sizes: like for like with Doctor
        assert config.model == preset(size, method="doctor").model


def test_the_registry_names_the_d3rlpy_family_beside_ours() -> None:
    from doctor_rl.methods import ALL_METHODS, EXTERNAL, is_external

    assert ALL_METHODS == ("doctor", "mtm", "dt", "dt_check", "iql", "cql", "td3bc", "bc")
    assert set(EXTERNAL.values()) == {"d3rlpy"}
    assert [is_external(m) for m in ("doctor", "dt", "iql", "bc")] == [False, False, True, True]
    with pytest.raises(ValueError, match=r"method must be one of doctor, .*, bc, got 'ppo'"):
        is_external("ppo")


def test_each_d3rlpy_method_is_one_registry_entry_the_worker_builds() -> None:
    """Issue 41 item 1: d3rlpy's methods are registry entries of one external kind; the
    worker (run in d3rlpy's own environment) builds a config for each and no other."""
    import importlib.util

    from doctor_rl.external.d3rlpy_adapter import D3RLPY, WORKER

    spec = importlib.util.spec_from_file_location("d3rlpy_worker", WORKER)
    assert spec is not None and spec.loader is not None
    worker = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(worker)
    assert list(worker.ALGORITHMS) == list(D3RLPY)
    assert [m.name for m in D3RLPY.values() if m.locomotion_reward_scaling] == ["iql"]


METHOD_NAMES = "doctor|mtm|dt|dt_check|iql|cql|td3bc|bc"


def test_no_code_outside_the_registry_compares_method_names() -> None:
    """Issue 41's bar: a method's behaviour is asked of the registry, never read off its
    name. A line that mentions a method and compares it with a method's name fails
    here, outside the registry (``doctor_rl/methods/``) and the CLI's defaults."""
    import re

    root = Path(__file__).resolve().parents[1] / "src" / "doctor_rl"
    compare = re.compile(
        rf"method\w*\W*(==|!=|\bin\b|\bnot in\b)\s*\(?[\"']({METHOD_NAMES})[\"']"
        rf"|[\"']({METHOD_NAMES})[\"']\s*(==|!=)\s*\w*method"
    )
    found = [
        f"{path.relative_to(root)}:{number}: {line.strip()}"
        for path in sorted(root.rglob("*.py"))
        if "methods" not in path.relative_to(root).parts and path.parent.name != "cli"
        for number, line in enumerate(path.read_text().splitlines(), start=1)
        if compare.search(line)
    ]
    assert not found, "\n".join(found)


@pytest.mark.parametrize("name", list(METHODS))
def test_acting_sees_what_training_showed(
    name: str, tiny_maze: EpisodeDataset, tmp_path: Path
) -> None:
    """Replaying a data episode through the policy (its observations, rewards and, in
    the history, its actions) gives at every step the action the model predicts for the
    training window that ends at that step, in the view training used for it: returns-
    to-go and states up to t, actions before t, the step inside the episode as the
    timestep. A history that drifted from the training windows by one step, a return
    token updated differently from the data's return-to-go, or timesteps counted from
    elsewhere would all break this."""
    from doctor_rl.doctor.model import inference_view
    from doctor_rl.dt.model import DecisionTransformer
    from doctor_rl.train import batch_to_tensors

    config = preset("tiny", method=name)  # type: ignore[arg-type]
    Trainer(config, tmp_path / "run", dataset=tiny_maze, progress=False).train()
    agent = doctor_rl.load(tmp_path / "run")
    context = config.resolved_context()
    returns_to_go = tiny_maze.returns_to_go(config.discount)
    lengths = tiny_maze.episode_lengths
    episode = int(np.argmax(lengths))
    start, length = int(tiny_maze.episode_starts[episode]), int(lengths[episode])
    assert length >= context + 3
    policy = agent.batched_policy(np.array([returns_to_go[start]]), DoubleCheckConfig(1))
    transformer = getattr(agent.model, "transformer", None)
    for t in range(context + 3):
        step = start + t
        acted = policy.act(tiny_maze.observations[step][None].copy())
        policy.actions[-1] = tiny_maze.actions[step][None].astype(np.float32)
        policy.observe(np.array([tiny_maze.rewards[step]]))
        first = max(0, t - context + 1)
        index = start + first + np.arange(context)  # the window's steps (all in the episode)
        window = {
            "observations": tiny_maze.observations[index][None].copy(),
            "actions": tiny_maze.actions[index][None].copy(),
            "rewards": tiny_maze.rewards[index][None].copy(),
            "returns_to_go": returns_to_go[index][None].astype(np.float32),
            "terminations": np.zeros((1, context), dtype=bool),
            "episode_ends": np.zeros((1, context), dtype=bool),
            "timesteps": (first + np.arange(context))[None].astype(np.int64),
            "mask": np.ones((1, context), dtype=bool),
        }
        batch = batch_to_tensors(window, agent.normalization)
        inputs = (batch["returns_to_go"], batch["states"], batch["actions"], batch["timesteps"])
        position = t - first
        with torch.no_grad():
            if transformer is None:  # DT: the causal output at s_t
                trained = agent.model(*inputs)[0, position]
            elif isinstance(transformer, DecisionTransformer):  # DT with the double check
                trained = transformer(*inputs)[0, position]
            else:
                view = torch.from_numpy(inference_view(context, position))
                trained = transformer(*inputs, view)["actions"][0, position]
        np.testing.assert_allclose(acted[0], trained.numpy(), atol=1e-5, err_msg=f"step {t}")


def test_a_method_from_its_own_package_trains_through_the_cli_with_one_registration(
    tiny_maze: EpisodeDataset, tmp_path: Path
) -> None:
    """Issue 41's bar: a toy return-conditioned method (``tests/toy_method/``) is added by
    one ``register_method`` line; ``doctor-rl train --method toy`` trains it 2 steps,
    logs its own metric, checkpoints it, and the agent loads it and acts."""
    import csv

    from typer.testing import CliRunner

    from doctor_rl.agent import Agent
    from doctor_rl.cli import app
    from doctor_rl.data.loaders import save_hdf5
    from doctor_rl.methods import register_method
    from tests.toy_method import ToyMethod

    data = save_hdf5(tiny_maze, tmp_path / "maze.hdf5")
    register_method(ToyMethod())
    try:
        out = tmp_path / "toy"
        args = ["train", "--method", "toy", "--preset", "tiny", "--steps", "2"]
        result = CliRunner().invoke(app, [*args, "--dataset", str(data), "--out", str(out)])
        assert result.exit_code == 0, result.output
        with (out / "metrics.csv").open() as f:
            rows = list(csv.DictReader(f))
        assert [r["step"] for r in rows] == ["1", "2"] and float(rows[-1]["action_mse"]) > 0
        assert "td" not in rows[0]  # no other method's columns
        agent = Agent.load(out)
        policy = agent.batched_policy(np.array([10.0, 20.0]))
        obs = np.zeros((2, tiny_maze.obs_dim), dtype=np.float32)
        assert policy.act(obs).shape == (2, tiny_maze.act_dim)
    finally:
        METHODS.pop("toy")


@pytest.mark.parametrize(
    ("method", "override", "named"),
    [
        ("dt", {"td_steps": 3}, "experimental.td_steps = 3"),
        ("dt", {"mask_ratios": (1.0,)}, "mask_ratios = (1.0,)"),
        ("mtm", {"value_lr": 1e-3}, "value_lr = 0.001"),
        ("dt_check", {"recon_weights": (0.0, 0.0, 1.0)}, "recon_weights = (0.0, 0.0, 1.0)"),
    ],
)
def test_a_method_refuses_fields_it_does_not_use(
    tiny_maze: EpisodeDataset, tmp_path: Path, method: str, override: dict[str, Any], named: str
) -> None:
    """Issue 41 item 1: DT has neither a value head nor masks, MTM no value head,
    dt_check no masks; a field of theirs set to anything but its default was ignored in
    silence, and is refused now, by name. Doctor takes them all."""
    config = preset("tiny", method=method, **override)
    with pytest.raises(ValueError, match=re.escape(named)):
        Trainer(config, tmp_path / method, dataset=tiny_maze, progress=False)
    Trainer(preset("tiny", method="doctor", **override), tmp_path / "d", dataset=tiny_maze)


def test_doctor_rl_methods_lists_the_registry() -> None:
    from typer.testing import CliRunner

    from doctor_rl.cli import app

    result = CliRunner().invoke(app, ["methods"])
    assert result.exit_code == 0
    names = [line.split()[0] for line in result.output.splitlines()]
    assert names == ["doctor", "mtm", "dt", "dt_check", "iql", "cql", "td3bc", "bc"]
    assert "dt_check   doctor-rl  value head" in result.output


def test_an_experiment_refuses_a_setting_one_of_its_methods_would_ignore(
    tmp_path: Path, minari_root: Path
) -> None:
    """``experiment alignment --methods doctor,dt --td-steps 3``: DT would ignore the TD
    length; refused before anything is built or trained."""
    from typer.testing import CliRunner

    from doctor_rl.cli import app

    args = ["experiment", "alignment", "--task", "maze2d-umaze", "--preset", "tiny"]
    result = CliRunner().invoke(
        app, [*args, "--methods", "doctor,dt", "--td-steps", "3", "--out", str(tmp_path / "e")]
    )
    assert result.exit_code == 2
    assert "method 'dt' has no value head and no masked views" in result.output
    assert not (tmp_path / "e").exists() and not minari_root.exists()
