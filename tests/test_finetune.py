"""Online fine-tuning: the buffer, Boltzmann selection, the loop, resume, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from safetensors.torch import load_file
from typer.testing import CliRunner

import doctor_rl
from doctor_rl.cli import app
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.doctor.double_check import boltzmann_choice
from doctor_rl.experiments.online import format_report, score_at, table
from doctor_rl.finetune import FinetuneConfig, FineTuner, TrajectoryBuffer, read_csv
from doctor_rl.methods import preset
from doctor_rl.train import Trainer
from tests.helpers import make_dataset

TINY_FT = {
    "env_steps": 600,  # two Maze2D episodes of 300 steps
    "updates_per_episode": 3,
    "eval_every": 300,
    "eval_episodes": 2,
    "num_candidates": 4,
    "eval_num_candidates": 4,
    "checkpoint_every": 1,
}


@pytest.fixture(scope="module")
def offline_run(tiny_maze: EpisodeDataset, tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("offline")
    Trainer(preset("tiny"), run, dataset=tiny_maze, progress=False).train()
    return run


def test_buffer_starts_with_exactly_the_top_fraction() -> None:
    data = make_dataset([5] * 40, seed=3)
    returns = data.episode_returns()
    buffer = TrajectoryBuffer(data, top_fraction=0.05)
    kept = np.sort(buffer.initial.episode_returns())
    np.testing.assert_allclose(kept, np.sort(returns)[-2:], rtol=1e-6)  # 5% of 40 = 2
    assert buffer.dataset().num_episodes == 2
    buffer.add(data.episode(0))
    assert buffer.dataset().num_episodes == 3
    restored = TrajectoryBuffer(data, 0.05)
    restored.restore_online(buffer.online_tensors())
    np.testing.assert_array_equal(restored.online[0].observations, data.episode(0).observations)
    np.testing.assert_array_equal(restored.online[0].final_observation, data.final_observations[0])  # type: ignore[index]


def test_boltzmann_selection_matches_its_distribution() -> None:
    q = np.array([[0.0, 0.01, 0.02, 0.05]])
    beta = 100.0
    expected = np.exp(beta * q[0]) / np.exp(beta * q[0]).sum()
    draws = 20_000
    rng = np.random.default_rng(0)
    chosen = boltzmann_choice(np.repeat(q, draws, axis=0), beta, rng)
    counts = np.bincount(chosen, minlength=4)
    chi2 = float((((counts - draws * expected) ** 2) / (draws * expected)).sum())
    assert chi2 < 16.3  # χ² with 3 degrees of freedom, p = 0.001
    # β → ∞ is the argmax; β = 0 is uniform; huge β·q does not overflow.
    sharp = boltzmann_choice(np.repeat(q, 500, axis=0), 1e6, rng)
    assert np.all(sharp == 3)
    flat = np.bincount(boltzmann_choice(np.zeros((8000, 4)), 0.0, rng), minlength=4)
    assert np.all(np.abs(flat / 8000 - 0.25) < 0.03)
    with pytest.raises(ValueError, match="beta"):
        boltzmann_choice(q, -1.0, rng)


def test_finetuning_adds_episodes_and_updates_weights(
    offline_run: Path, tiny_maze: EpisodeDataset, tmp_path: Path
) -> None:
    out = tmp_path / "ft"
    tuner = FineTuner(
        offline_run, out, FinetuneConfig(**TINY_FT), dataset=tiny_maze, progress=False
    )
    initial = tuner.buffer.initial.num_episodes
    summary = tuner.run()
    assert summary["episodes"] == 2 and summary["env_steps"] == 600 and summary["updates"] == 6
    assert len(tuner.buffer.online) == 2
    assert tuner.trainer.dataset.num_episodes == initial + 2
    assert [row["env_steps"] for row in summary["evaluations"]] == [0, 300, 600]
    before = load_file(str(out / "checkpoints" / "step_00000000" / "weights.safetensors"))
    after = load_file(str(out / "checkpoints" / "step_00000600" / "weights.safetensors"))
    offline = load_file(str(doctor_rl.load(offline_run).checkpoint / "weights.safetensors"))
    assert all(np.array_equal(before[k].numpy(), offline[k].numpy()) for k in offline)
    assert any(not np.array_equal(after[k].numpy(), offline[k].numpy()) for k in offline)
    record = json.loads((out / "finetune.json").read_text())
    assert (
        record["config"]["explore"] == "boltzmann" and record["exploration"]["mode"] == "boltzmann"
    )
    assert record["exploration"]["return_window"] == pytest.approx(2 * record["exploration_target"])
    assert record["dataset"]["content_hash"] == tiny_maze.content_hash()
    # The fine-tuned folder is a run folder: load it and evaluate it like an offline run.
    agent = doctor_rl.load(out)
    assert agent.checkpoint.name == "step_00000600"
    action = agent.policy(target_return=1.0, num_candidates=2).act(np.zeros(4, dtype=np.float32))
    assert action.shape == (2,)


def test_resume_mid_finetuning_continues_identically(
    offline_run: Path, tiny_maze: EpisodeDataset, tmp_path: Path
) -> None:
    config = {**TINY_FT, "explore": "max", "eval_every": 600, "eval_episodes": 1}
    straight = tmp_path / "straight"
    FineTuner(offline_run, straight, FinetuneConfig(**config), tiny_maze, progress=False).run()
    split = tmp_path / "split"
    FineTuner(offline_run, split, FinetuneConfig(**config), tiny_maze, progress=False).run(
        until_episodes=1
    )
    with pytest.raises(FileExistsError, match="--resume"):
        FineTuner(offline_run, split, FinetuneConfig(**config), tiny_maze, progress=False).run()
    FineTuner(offline_run, split, FinetuneConfig(**config), tiny_maze, progress=False).run(
        resume=True
    )
    final = "checkpoints/step_00000600"
    a = load_file(str(straight / final / "weights.safetensors"))
    b = load_file(str(split / final / "weights.safetensors"))
    assert a.keys() == b.keys()
    assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)
    timing = {"rollout_s", "update_s", "wall_s"}
    for log in ("episodes.csv", "evaluations.csv"):
        rows = [read_csv(folder / log) for folder in (straight, split)]
        untimed = [[{k: v for k, v in r.items() if k not in timing} for r in rs] for rs in rows]
        assert untimed[0] == untimed[1] and len(untimed[0]) > 1
    with pytest.raises(ValueError, match="differs"):
        changed = FinetuneConfig(**{**config, "beta": 5.0})
        FineTuner(offline_run, split, changed, tiny_maze, progress=False).run(resume=True)


def test_finetuning_needs_a_doctor_run(tiny_maze: EpisodeDataset, tmp_path: Path) -> None:
    run = tmp_path / "mtm"
    Trainer(preset("tiny", method="mtm"), run, dataset=tiny_maze, progress=False).train()
    with pytest.raises(ValueError, match="value head"):
        FineTuner(run, tmp_path / "ft", FinetuneConfig(**TINY_FT), tiny_maze, progress=False)
    with pytest.raises(ValueError, match="explore"):
        FinetuneConfig(explore="greedy").check()  # type: ignore[arg-type]


def test_online_table_against_a_hand_made_example() -> None:
    def evals(*points: tuple[int, float]) -> list[dict[str, float]]:
        return [{"env_steps": s, "normalized_mean": v, "return_mean": 10 * v} for s, v in points]

    runs = [
        {"explore": "boltzmann", "evaluations": evals((0, 10.0), (20_300, 30.0))},
        {"explore": "boltzmann", "evaluations": evals((0, 20.0), (20_100, 20.0))},
    ]
    assert score_at(runs[0]["evaluations"], 20_000) == {
        "env_steps": 20_300,
        "normalized_mean": 30.0,
        "return_mean": 300.0,
    }
    rows = table(runs, ["boltzmann"], [20_000, 100_000])
    assert rows[0]["before_normalized_mean"] == 15.0 and rows[0]["after_normalized_mean"] == 25.0
    assert rows[0]["after_normalized_mean_std"] == 5.0 and rows[0]["delta_normalized_mean"] == 10.0
    assert rows[1]["seeds"] == 0  # nobody reached 100k
    summary = {
        "task": "t",
        "preset": "tiny",
        "seeds": [0, 1],
        "explore": ["boltzmann"],
        "report_at": [20_000, 100_000],
        "table": rows,
        "evaluation_target": 1.0,
        "exploration_target": 1.0,
        "finetune_config": {
            "eval_episodes": 2,
            "window_factor": 2,
            "beta": 100,
            "num_candidates": 4,
        },
        "dataset": {"spec": "t", "content_hash": "abc"},
        "code_version": "x",
        "wall_s": 1.0,
    }
    report = format_report(summary)
    assert "15.0 → 25.0 ± 5.0 (+10.0)" in report and "not run" in report


def test_cli_finetune_and_experiment(minari_root: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    built = runner.invoke(app, ["data", "build", "maze2d-umaze", "--steps", "2000", "--quiet"])
    assert built.exit_code == 0, built.output
    offline = tmp_path / "offline"
    trained = runner.invoke(
        app,
        ["train", "--preset", "tiny", "--out", str(offline), "--quiet"],
    )
    assert trained.exit_code == 0, trained.output
    options = [
        "--env-steps", "300", "--updates-per-episode", "2", "--eval-every", "300",
        "--eval-episodes", "1", "--num-candidates", "2", "--eval-num-candidates", "2",
    ]  # fmt: skip
    out = tmp_path / "ft"
    done = runner.invoke(app, ["finetune", str(offline), "--out", str(out), *options, "--quiet"])
    assert done.exit_code == 0, done.output
    assert "normalised score" in done.output and (out / "finetune_summary.json").exists()
    bad = runner.invoke(
        app, ["finetune", str(offline), "--out", str(tmp_path / "x"), "--explore", "hot"]
    )
    assert bad.exit_code == 2 and "--explore" in bad.output
    missing = runner.invoke(
        app, ["finetune", str(tmp_path / "nothing"), "--out", str(tmp_path / "y")]
    )
    assert missing.exit_code == 2 and "not a doctor-rl run folder" in missing.output
    experiment = tmp_path / "online"
    args = ["experiment", "online", "--preset", "tiny", "--seeds", "1", "--out", str(experiment)]
    result = runner.invoke(
        app, [*args, "--explore", "boltzmann,single", "--report-at", "300", *options, "--quiet"]
    )
    assert result.exit_code == 0, result.output
    payload = json.loads((experiment / "online.json").read_text())
    assert [r["explore"] for r in payload["runs"]] == ["boltzmann", "single"]
    assert payload["runs"][1]["finetune"]["exploration"]["num_candidates"] == 1
    assert (experiment / "online.png").stat().st_size > 0
    assert "plain fine-tuning" in (experiment / "online.md").read_text()
