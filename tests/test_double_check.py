"""The double check, the skill-dial policy, evaluation, and the train/eval/quickstart CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

import doctor_rl
from doctor_rl.agent import Agent
from doctor_rl.cli import app
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.return_token import ReturnToken
from doctor_rl.doctor.double_check import (
    BatchedDoctorPolicy,
    DoubleCheckConfig,
    candidate_return_windows,
)
from doctor_rl.envs import make_env
from doctor_rl.evaluate import evaluate, evaluate_targets
from doctor_rl.experiments.controls import selection_mode
from doctor_rl.methods import preset
from doctor_rl.train import Trainer


@pytest.fixture(scope="module")
def agent(tiny_maze: EpisodeDataset, tmp_path_factory: pytest.TempPathFactory) -> Agent:
    run = tmp_path_factory.mktemp("run")
    Trainer(preset("tiny"), run, dataset=tiny_maze, progress=False).train()
    loaded: Agent = doctor_rl.load(run)
    return loaded


@pytest.mark.parametrize("mode", ["alignment", "max"])
def test_selection_rule(agent: Agent, mode: str) -> None:
    target = 5.0
    policy = agent.batched_policy(
        np.full(3, target),
        DoubleCheckConfig(num_candidates=16, mode=mode, return_window=2.0),
        seed=1,
    )
    env = make_env(agent.task)
    obs = np.stack([env.reset(seed=i)[0] for i in range(3)])
    actions = policy.act(obs)
    assert actions.shape == (3, 2) and np.abs(actions).max() <= 1
    candidates = policy.last_candidates
    assert candidates["returns"].shape == (3, 16)
    assert np.all(np.abs(candidates["returns"] - target) <= 2.0)
    q = candidates["q"]
    expected = np.abs(q - target).argmin(1) if mode == "alignment" else q.argmax(1)
    np.testing.assert_array_equal(candidates["chosen"], expected)
    np.testing.assert_allclose(policy.last_q, q[np.arange(3), expected])


def test_random_mode_ignores_q_and_picks_every_candidate(agent: Agent) -> None:
    """The control: the same candidates, chosen uniformly, whatever q says."""
    policy = agent.batched_policy(
        np.full(4, 5.0), DoubleCheckConfig(num_candidates=4, mode="random", return_window=2.0)
    )
    env = make_env(agent.task)
    obs = np.stack([env.reset(seed=i)[0] for i in range(4)])
    chosen = []
    for _ in range(20):
        actions = policy.act(obs)
        picked = policy.last_candidates["chosen"]
        all_actions = policy.last_candidates["actions"]
        np.testing.assert_array_equal(actions, all_actions[np.arange(4), picked])
        chosen.append(picked)
    counts = np.bincount(np.concatenate(chosen), minlength=4)
    assert (counts > 0).all(), counts  # 80 draws from 4: each index appears


@pytest.mark.parametrize("offset", [-1.5, 0.0, 1.5])
def test_offset_mode_takes_the_candidate_asked_for_target_plus_offset(
    agent: Agent, offset: float
) -> None:
    """The constant-bias control: the candidate whose return is closest to R + c, not q's."""
    target = 5.0
    policy = agent.batched_policy(
        np.full(3, target),
        DoubleCheckConfig(num_candidates=32, mode=f"offset{offset:+g}", return_window=2.0),
        seed=3,
    )
    env = make_env(agent.task)
    obs = np.stack([env.reset(seed=i)[0] for i in range(3)])
    for _ in range(3):
        wanted = policy.current_targets + offset
        actions = policy.act(obs)
        returns, chosen = policy.last_candidates["returns"], policy.last_candidates["chosen"]
        np.testing.assert_array_equal(chosen, np.abs(returns - wanted[:, None]).argmin(1))
        np.testing.assert_array_equal(
            actions, policy.last_candidates["actions"][np.arange(3), chosen]
        )
        picked = returns[np.arange(3), chosen]
        assert np.all(np.abs(picked - wanted) < 0.5), picked  # 32 draws in ±2
        policy.observe(np.array([0.0, 1.0, 2.0]))  # three different next targets
    with pytest.raises(ValueError, match="'offset' needs a finite number"):
        DoubleCheckConfig(mode="offset")
    with pytest.raises(ValueError, match="'alignment' takes no argument"):
        DoubleCheckConfig(mode="alignment+1")
    with pytest.raises(ValueError, match="--offset is only used by --mode offset"):
        selection_mode("alignment", 1.0)


def test_target_update_and_sliding_window(agent: Agent) -> None:
    gamma = agent.config.discount
    policy = agent.policy(target_return=10.0, num_candidates=4)
    env = make_env(agent.task)
    obs, _ = env.reset(seed=0)
    target = 10.0
    for _ in range(3 * agent.config.resolved_context()):  # well past the window length
        action = policy.act(obs)
        obs, reward, _, _, _ = env.step(action)
        policy.observe(float(reward))
        target = (target - float(reward)) / gamma
        assert policy.target_return == pytest.approx(target)


@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_candidate_windows_current_and_shifted(gamma: float) -> None:
    """Both kinds put each candidate's return at the current position; "current" leaves
    the past untouched, "shifted" keeps every window a return-to-go sequence of the
    same rewards (R_j = r_j + γ R_(j+1)), and positions after p are never touched."""
    scale, p, k = 10.0, 2, 4
    rewards = np.array([[1.0, 2.0], [0.5, 0.0]])  # r_0, r_1 of two environments
    target = np.array([30.0, 12.0])  # R_2
    history = np.zeros((2, k))
    history[:, 2] = target
    history[:, 1] = rewards[:, 1] + gamma * history[:, 2]
    history[:, 0] = rewards[:, 0] + gamma * history[:, 1]
    returns = torch.tensor(history / scale, dtype=torch.float32)
    candidates = target[:, None] + np.array([[-3.0, 0.0, 5.0], [1.0, 2.0, -4.0]])
    token = ReturnToken(scale)
    current = candidate_return_windows(returns, candidates, target, p, token, gamma, "current")
    shifted = candidate_return_windows(returns, candidates, target, p, token, gamma, "shifted")
    assert current.shape == shifted.shape == (6, k)
    for out in (current, shifted):
        np.testing.assert_allclose(out[:, p].numpy() * scale, candidates.reshape(-1), rtol=1e-6)
        assert torch.all(out[:, p + 1 :] == 0)
    np.testing.assert_array_equal(current[:, :p].numpy(), np.repeat(returns[:, :p], 3, axis=0))
    tokens = shifted.numpy().astype(np.float64) * scale
    steps = np.repeat(rewards, 3, axis=0)
    for j in range(p):  # the same rewards link consecutive return tokens
        np.testing.assert_allclose(tokens[:, j], steps[:, j] + gamma * tokens[:, j + 1], rtol=1e-5)
    with pytest.raises(ValueError, match="candidate_history"):
        candidate_return_windows(returns, candidates, target, p, token, gamma, "all")


def test_shifted_candidates_change_q_only_past_the_first_step(agent: Agent) -> None:
    """At t = 0 there is no past return token, so both kinds give the same candidates;
    at t = 1 the "shifted" windows differ, so the candidate actions and their q do."""
    env = make_env(agent.task)
    q = {}
    for history in ("current", "shifted"):
        config = DoubleCheckConfig(
            num_candidates=8, return_window=20.0, candidate_history=history, bf16=False
        )
        policy = agent.batched_policy(np.array([10.0]), config, seed=3)
        obs, _ = env.reset(seed=0)
        q[history] = []
        for _ in range(2):
            action = policy.act(obs[None])
            q[history].append(policy.last_candidates["q"])
            obs, reward, *_ = env.step(action[0])
            policy.observe(np.array([reward]))
    np.testing.assert_allclose(q["current"][0], q["shifted"][0], rtol=1e-5)  # float rounding
    assert not np.allclose(q["current"][1], q["shifted"][1], rtol=1e-4, atol=0)


def test_q_is_fp32_under_bf16_proposals(agent: Agent) -> None:
    """With the bf16 reconstruction pass (``bf16=True``), the candidates' q are still the
    fp32 value of their actions: in bf16 they would tie (docs/log/v0.1.md)."""
    config = DoubleCheckConfig(num_candidates=32, return_window=20.0, bf16=True)
    policy = agent.batched_policy(np.array([10.0]), config, seed=2)
    env = make_env(agent.task)
    policy.act(env.reset(seed=0)[0][None])
    returns, states, actions, timesteps, p = policy.window()  # the window act() used
    candidate_actions = torch.from_numpy(policy.last_candidates["actions"][0]).float()
    with torch.no_grad():
        q = agent.model.candidate_values(
            returns.repeat_interleave(32, 0), states, actions, timesteps, p, candidate_actions
        )
    fp32 = q.double().numpy() * agent.normalization.return_scale
    np.testing.assert_allclose(policy.last_candidates["q"][0], fp32, rtol=1e-6, atol=1e-9)


def test_single_candidate_uses_the_target_itself(agent: Agent) -> None:
    policy = agent.batched_policy(np.array([7.0]), DoubleCheckConfig(num_candidates=1))
    env = make_env(agent.task)
    policy.act(env.reset(seed=0)[0][None])
    np.testing.assert_array_equal(policy.last_candidates["returns"], [[7.0]])


def test_target_score_maps_to_return(agent: Agent) -> None:
    ref = agent.task.reference()
    assert agent.target_from_score(100.0) == pytest.approx(ref.max_score)
    with pytest.raises(ValueError):
        agent.policy()


def test_evaluate_records_everything(agent: Agent, tmp_path: Path) -> None:
    result = evaluate(
        agent, 3.0, episodes=2, seed=4, double_check=DoubleCheckConfig(num_candidates=3)
    )
    assert result.returns.shape == (2,) and (result.lengths == agent.task.max_episode_steps).all()
    path = result.save(tmp_path / "eval.json")
    payload = json.loads(path.read_text())
    for key in (
        "task",
        "dataset",
        "checkpoint",
        "config",
        "seed",
        "code_version",
        "returns",
        "normalized_mean",
        "reference",
        "double_check",
        "discounted_returns",
        "return_token",
    ):
        assert key in payload, key
    assert payload["dataset"]["content_hash"] == agent.dataset_record["content_hash"]
    token = payload["return_token"]
    assert token["discount"] == agent.config.discount == 1.0 and token["bounded"]
    assert token["low"] == agent.normalization.return_token_min
    assert token["high"] == agent.normalization.return_token_max
    again = evaluate(
        agent, 3.0, episodes=2, seed=4, double_check=DoubleCheckConfig(num_candidates=3)
    )
    np.testing.assert_array_equal(result.returns, again.returns)  # seeded


def test_several_targets_in_one_batch_match_one_at_a_time(agent: Agent) -> None:
    """With a single candidate (no sampling) the batched evaluation of two targets gives
    each target what its own evaluation gives: batching does not mix the targets."""
    check = DoubleCheckConfig(num_candidates=1, bf16=False)
    together = evaluate_targets(agent, [2.0, 30.0], episodes=2, seed=4, double_check=check)
    assert [r.target_return for r in together] == [2.0, 30.0]
    for result in together:
        alone = evaluate(agent, result.target_return, episodes=2, seed=4, double_check=check)
        assert result.returns.shape == (2,)
        np.testing.assert_allclose(result.returns, alone.returns)
        np.testing.assert_array_equal(result.lengths, alone.lengths)
        assert result.payload["batched_targets"] == 2


def test_cli_train_and_eval(minari_root: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    assert (
        runner.invoke(
            app, ["data", "build", "maze2d-umaze", "--steps", "2000", "--quiet"]
        ).exit_code
        == 0
    )
    run = tmp_path / "run"
    trained = runner.invoke(
        app, ["train", "--task", "maze2d-umaze", "--preset", "tiny", "--out", str(run), "--quiet"]
    )
    assert trained.exit_code == 0, trained.output
    again = runner.invoke(app, ["train", "--preset", "tiny", "--out", str(run), "--quiet"])
    assert again.exit_code == 2 and "--resume" in again.output
    masked = tmp_path / "masked"
    options = ["--mask-ratios", "1.0", "--recon-weights", "0,0,1"]
    args = ["train", "--task", "maze2d-umaze", "--preset", "tiny", "--out", str(masked), "--quiet"]
    assert runner.invoke(app, [*args, *options]).exit_code == 0
    config = json.loads((masked / "config.json").read_text())
    assert config["mask_ratios"] == [1.0] and config["recon_weights"] == [0.0, 0.0, 1.0]
    resumed = runner.invoke(app, ["train", "--resume", "--out", str(masked), *options, "--quiet"])
    assert resumed.exit_code == 0, resumed.output  # the run's own values are no contradiction
    averaged = tmp_path / "averaged"
    args[-2] = str(averaged)
    assert runner.invoke(app, [*args, "--return-token", "average"]).exit_code == 0
    assert json.loads((averaged / "config.json").read_text())["model"]["return_token"] == "average"
    norm = json.loads((averaged / "normalization.json").read_text())
    assert norm["return_token_horizon"] == 1000
    other = ["train", "--resume", "--out", str(averaged), "--quiet", "--preset", "tiny"]
    assert runner.invoke(app, other).exit_code == 0  # the preset's sizes, the run's token
    refused = runner.invoke(app, [*other, "--return-token", "return_to_go"])
    assert refused.exit_code == 2 and "--return-token return_to_go" in refused.output
    out = tmp_path / "eval.json"
    evaluated = runner.invoke(
        app,
        [
            "eval",
            str(run),
            "--target-return",
            "4",
            "--episodes",
            "2",
            "--num-candidates",
            "3",
            "--out",
            str(out),
            "--quiet",
        ],
    )
    assert evaluated.exit_code == 0, evaluated.output
    assert "achieved" in evaluated.output and json.loads(out.read_text())["episodes"] == 2
    bad = runner.invoke(app, ["eval", str(tmp_path / "nothing"), "--target-return", "1"])
    assert bad.exit_code == 2
    control = ["eval", str(run), "--target-return", "4", "--episodes", "1", "--quiet"]
    control += ["--num-candidates", "3", "--mode", "offset"]
    for offset in ("2", "-2"):
        assert runner.invoke(app, [*control, "--offset", offset]).exit_code == 0
    names = {p.name for p in (run / "eval").iterdir()}
    assert {"target_4_seed0_N3_offset+2.json", "target_4_seed0_N3_offset-2.json"} <= names
    misused = runner.invoke(app, [*control[:-2], "--offset", "2"])  # mode alignment
    assert misused.exit_code == 2 and "only used by --mode offset" in misused.output


def test_quickstart_default_stage_builds_hopper_and_dials(
    minari_root: Path, tmp_path: Path
) -> None:
    """The default task builds its dataset when absent (here a tiny one is there first,
    so the test does not train PPO for a minute) and evaluates six targets in one batch."""
    pytest.importorskip("stable_baselines3")
    from doctor_rl.data.build import build_dataset
    from doctor_rl.experiments.quickstart import DEFAULT_TASK, publish, run_quickstart

    assert DEFAULT_TASK == "hopper-short-replay"
    build_dataset(DEFAULT_TASK, policy_steps=2048, checkpoint_every=2048, progress=False)
    out = tmp_path / "qs"
    summary = run_quickstart(out, preset_name="tiny", episodes=2, num_candidates=2, progress=False)
    assert summary["task"] == DEFAULT_TASK and len(summary["rows"]) == 7
    assert {"rises_at_every_step", "mean_abs_error_share_of_range"} <= set(summary["dial"])
    assert len(list(out.glob("eval_*.json"))) == 7
    copied = publish(out, tmp_path / "results")
    assert [p.name for p in copied] == ["quickstart.md", "quickstart.json", "quickstart.png"]


def test_dial_summary_measures_the_bar() -> None:
    from doctor_rl.experiments.quickstart import dial_summary

    rows = [
        {"target": f"p{t}", "graded": True, "target_return": t, "achieved_return": a}
        for t, a in ((10, 20), (50, 40), (90, 100))
    ] + [{"target": "max", "graded": False, "target_return": 200, "achieved_return": 0}]
    dial = dial_summary(rows, 0.0, 100.0)
    assert dial["rises_at_every_step"] is True
    assert dial["mean_abs_error"] == pytest.approx(10.0)
    assert dial["mean_abs_error_share_of_range"] == pytest.approx(0.1)
    rows[1]["achieved_return"] = 10
    assert dial_summary(rows, 0.0, 100.0)["rises_at_every_step"] is False


@pytest.mark.parametrize("mode", ["alignment", "boltzmann", "random"])
def test_ended_episodes_cost_nothing_and_change_no_other_episode(agent: Agent, mode: str) -> None:
    """Skipping the environments whose episode has ended leaves every running one's
    actions exactly as they are with all computed (each draws from its own stream)."""
    config = DoubleCheckConfig(num_candidates=8, return_window=2.0, mode=mode, beta=3.0)
    targets = np.array([3.0, 5.0, 7.0, 9.0])
    every = agent.batched_policy(targets, config, seed=4)
    skipping = agent.batched_policy(targets, config, seed=4)
    assert isinstance(skipping, BatchedDoctorPolicy)
    rows: list[int] = []
    predict = skipping.doctor.transformer.predict_at

    def counted(returns: torch.Tensor, *args: object) -> dict[str, torch.Tensor]:
        rows.append(returns.shape[0])
        return predict(returns, *args)  # type: ignore[arg-type]

    skipping.doctor.transformer.predict_at = counted  # type: ignore[method-assign]
    rng = np.random.default_rng(0)
    active = np.ones(4, dtype=bool)
    try:
        for step in range(10):
            if step == 3:
                active[1] = False
            if step == 6:
                active[[0, 3]] = False  # one left: computed with one other row (see _rows)
            obs = rng.normal(size=(4, 4)).astype(np.float32)
            everything, skipped = every.act(obs), skipping.act(obs, active)
            np.testing.assert_array_equal(skipped[active], everything[active])
            assert not skipped[~active].any()
            rewards = rng.uniform(0, 1, size=4) * active
            every.observe(rewards)
            skipping.observe(rewards)
    finally:
        del skipping.doctor.transformer.predict_at
    # Both policies share the agent's model: its calls alternate, all-computing first.
    assert rows[0::2] == [32] * 10
    assert rows[1::2] == [32] * 3 + [24] * 3 + [16] * 4


def test_the_core_knows_the_papers_rules_and_the_controls_come_with_the_experiments() -> None:
    """Without doctor_rl.experiments.controls the double check offers what the paper
    and the released code use; asking for a control says where it lives (issue 24)."""
    import subprocess
    import sys

    probe = (
        "from doctor_rl.doctor.double_check import DoubleCheckConfig\n"
        "for mode in ('alignment', 'max', 'boltzmann'): DoubleCheckConfig(mode=mode)\n"
        "for field, value in (('mode', 'random'), ('candidate_history', 'shifted')):\n"
        "    try:\n"
        "        DoubleCheckConfig(**{field: value})\n"
        "    except ValueError as error:\n"
        "        print(error)\n"
        "import doctor_rl.experiments.controls\n"
        "DoubleCheckConfig(mode='random', candidate_history='shifted')\n"
        "print('registered')\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=120
    )
    lines = done.stdout.splitlines()
    assert len(lines) == 3 and lines[-1] == "registered", done.stdout
    assert all("doctor_rl.experiments.controls" in line for line in lines[:2]), lines
    assert "alignment, max, boltzmann" in lines[0] and "current" in lines[1], lines
