"""DT and MTM in the same framework, the alignment metrics and the experiment command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import doctor_rl
from doctor_rl.config import ModelConfig
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.doctor.double_check import BatchedDoctorPolicy, DoubleCheckConfig
from doctor_rl.dt.model import BatchedDTPolicy, DecisionTransformer
from doctor_rl.evaluate import evaluate
from doctor_rl.experiments.metrics import (
    alignment_metrics,
    literature_grid,
    literature_metrics,
    spearman,
)
from doctor_rl.methods import preset
from doctor_rl.train import Trainer


def test_dt_is_causal() -> None:
    torch.manual_seed(0)
    model = DecisionTransformer(
        4, 2, 5, ModelConfig(width=32, encoder_layers=1, decoder_layers=1, heads=2, dropout=0.0)
    ).eval()
    returns, states = torch.randn(2, 5), torch.randn(2, 5, 4)
    actions, timesteps = torch.rand(2, 5, 2), torch.arange(5).repeat(2, 1)
    base = model(returns, states, actions, timesteps)
    changed = actions.clone()
    changed[:, 2:] = -changed[:, 2:]  # a_t and later must not affect the prediction of a_≤2
    torch.testing.assert_close(base[:, :3], model(returns, states, changed, timesteps)[:, :3])
    other = returns.clone()
    other[:, 2] += 5.0  # ... but R_2 does
    assert not torch.allclose(base[:, 2], model(other, states, actions, timesteps)[:, 2])


@pytest.mark.parametrize("method", ["dt", "mtm"])
def test_baseline_trains_loads_and_evaluates(
    method: str, tiny_maze: EpisodeDataset, tmp_path: Path
) -> None:
    config = preset("tiny", method=method)  # type: ignore[arg-type]
    assert config.method == method and config.discount == 1.0  # one γ for every method
    Trainer(config, tmp_path / method, dataset=tiny_maze, progress=False).train()
    agent = doctor_rl.load(tmp_path / method)
    policy = agent.batched_policy(np.full(2, 3.0))
    if method == "dt":
        assert isinstance(policy, BatchedDTPolicy)
    else:
        assert isinstance(policy, BatchedDoctorPolicy) and policy.config.num_candidates == 1
    result = evaluate(agent, 3.0, episodes=2)
    assert result.payload["method"] == method and result.returns.shape == (2,)


def test_mtm_trains_no_value_head(tiny_maze: EpisodeDataset, tmp_path: Path) -> None:
    trainer = Trainer(
        preset("tiny", method="mtm"), tmp_path / "mtm", dataset=tiny_maze, progress=False
    )
    before = [p.detach().clone() for p in trainer.model.value_head.parameters()]  # type: ignore[union-attr]
    trainer.train()
    after = list(trainer.model.value_head.parameters())  # type: ignore[union-attr]
    assert all(torch.equal(a, b) for a, b in zip(before, after, strict=True))


def test_metrics_on_a_hand_made_example() -> None:
    # Data returns span [0, 10]; targets 2, 8 inside, 12, 15 beyond.
    metrics = alignment_metrics([2, 8, 12, 15], [3, 6, 12, 11], data_min=0.0, data_max=10.0)
    assert metrics["error_inside"] == pytest.approx((1 + 2) / 2 / 10)
    assert metrics["error_beyond"] == pytest.approx((0 + 4) / 2 / 10)
    assert metrics["spearman"] == pytest.approx(0.8)
    assert metrics["best"] == 12
    assert spearman([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    assert spearman([1, 2, 2, 3], [1, 2, 2, 3]) == pytest.approx(1.0)
    assert np.isnan(spearman([1, 2, 3], [5, 5, 5]))


def test_radt_error_on_a_hand_made_example() -> None:
    """RADT's grid (percentiles 5 … 95 in 7 steps, then 1.0–3.0 × the best) and its error
    in points of the reference range, per seed and then averaged."""
    targets, kinds = literature_grid(np.arange(101.0))  # percentile p of 0 … 100 is p
    assert targets == pytest.approx([5, 20, 35, 50, 65, 80, 95, 100, 150, 200, 250, 300])
    assert kinds == ["percentile"] * 7 + ["band"] * 5
    kinds = ["percentile", "percentile", "band"]
    # reference range 0 … 200: an error of 2 return units is 1 point
    m = literature_metrics(kinds, [10, 20, 300], [[12, 20, 200], [10, 24, 300]], 0.0, 200.0)
    assert m["radt_error_by_seed"] == pytest.approx([0.5, 1.0])
    assert m["radt_error"] == pytest.approx(0.75) and m["radt_error_seed_std"] == pytest.approx(
        0.25
    )
    assert m["band_error_by_seed"] == pytest.approx([50.0, 0.0]) and m["band_error"] == 25.0
    with pytest.raises(ValueError, match="one entry per target"):
        literature_metrics(kinds, [10, 20], [[1, 2, 3]], 0.0, 1.0)


def test_alignment_experiment_end_to_end(minari_root: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from doctor_rl.cli import app

    runner = CliRunner()
    assert (
        runner.invoke(
            app, ["data", "build", "maze2d-umaze", "--steps", "2000", "--quiet"]
        ).exit_code
        == 0
    )
    out = tmp_path / "align"
    args = [
        "experiment",
        "alignment",
        "--task",
        "maze2d-umaze",
        "--methods",
        "doctor,dt,mtm",
        "--seeds",
        "1",
        "--preset",
        "tiny",
        "--targets",
        "2,30",
        "--episodes",
        "1",
        "--num-candidates",
        "2",
        "--out",
        str(out),
        "--quiet",
    ]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "alignment.json").read_text())
    assert {g["method"] for g in summary["groups"]} == {"doctor", "dt", "mtm"}
    assert len(summary["records"]) == 3 * 2 * 1  # methods × targets × episodes
    assert (out / "alignment.png").read_bytes()[:4] == b"\x89PNG"
    table = (out / "alignment.md").read_text()
    assert "| 0% | doctor | 2 |" in table and "| 0% | dt | 1 |" in table
    again = runner.invoke(app, args)  # reuses the finished runs and evaluations
    assert (
        again.exit_code == 0
        and json.loads((out / "alignment.json").read_text())["records"] == summary["records"]
    )
    doctor_only = [*args[:5], "doctor", *args[6:]]
    control = runner.invoke(app, [*doctor_only, "--mode", "offset", "--offset", "3"])
    assert control.exit_code == 0, control.output
    assert "closest to R +3 (ignores q)" in (out / "alignment.md").read_text()
    evals = sorted(p.name for p in (out / "runs" / "doctor-top0-s0" / "eval").iterdir())
    assert sum("_offset+3_" in name for name in evals) == 2, evals  # one cache per target


def test_dt_with_the_double_check_trains_resumes_and_chooses_by_q(
    tiny_maze: EpisodeDataset, tmp_path: Path
) -> None:
    """Issue 38 item 6(a): DT with Doctor's value head. Its value pass is causal and
    return-blind; training moves the value head and resumes bit for bit; acting, its
    candidates' actions differ (DT's action follows the return token) and alignment
    mode executes the one whose q is closest to the target."""
    from safetensors.torch import load_file

    from doctor_rl.agent import load
    from doctor_rl.dt.check import CheckedDT

    config = preset("tiny", method="dt_check")
    straight = Trainer(config, tmp_path / "a", dataset=tiny_maze, progress=False)
    model = straight.model
    assert isinstance(model, CheckedDT)
    before = [p.detach().clone() for p in model.value_head.parameters()]
    draw = torch.Generator().manual_seed(0)  # not the training's stream
    states = torch.randn(2, 4, tiny_maze.obs_dim, generator=draw)
    actions = torch.rand(2, 4, tiny_maze.act_dim, generator=draw)
    timesteps = torch.arange(4).repeat(2, 1)
    model.eval()
    with torch.no_grad():
        base = model.transformer.value_latents(states, actions, timesteps)
        later = states.clone()
        later[:, 2:] += 1.0
        moved = model.transformer.value_latents(later, actions, timesteps)
        torch.testing.assert_close(base[:, :2], moved[:, :2])  # nothing from the future
        assert not torch.allclose(base[:, 2], moved[:, 2])
    summary = straight.train()
    assert np.isfinite(summary["final"]["td"]) and summary["value_check"]["steps"] > 0
    assert any(
        not torch.equal(a, b) for a, b in zip(before, model.value_head.parameters(), strict=True)
    )
    interrupted = Trainer(config, tmp_path / "b", dataset=tiny_maze, progress=False)
    interrupted.train(until=3)
    Trainer(config, tmp_path / "b", dataset=tiny_maze, progress=False).train(resume=True)
    a, b = (
        load_file(str(tmp_path / r / "checkpoints/step_00000006/weights.safetensors"))
        for r in ("a", "b")
    )
    assert all(torch.equal(a[k], b[k]) for k in a)
    agent = load(tmp_path / "a")
    target = float(agent.normalization.dataset_return_max)
    check = DoubleCheckConfig(num_candidates=8, return_window_fraction=1.0, mode="alignment")
    policy = agent.batched_policy(np.array([target, target]), check)
    assert isinstance(policy, BatchedDoctorPolicy)
    from doctor_rl.envs import make_env

    env = make_env("maze2d-umaze")
    obs, _ = env.reset(seed=0)
    policy.act(np.stack([obs, obs]).astype(np.float32))
    env.close()
    got = policy.last_candidates
    spread = got["actions"][0].std(axis=0).mean()
    assert spread > 1e-4  # the candidates are not one action
    gap = np.abs(got["q"] - target)
    np.testing.assert_array_equal(got["chosen"], gap.argmin(axis=1))
