"""Training: losses fall, checkpoints are safetensors + JSON, resume is bit-identical."""

from __future__ import annotations

import csv
import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from doctor_rl.config import EXPERIMENTAL_FIELDS, RUNTIME_FIELDS, TrainConfig
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.doctor.model import inference_view
from doctor_rl.doctor.network import Doctor, joint_loss
from doctor_rl.methods import preset
from doctor_rl.methods.base import StepInputs
from doctor_rl.train import Trainer, batch_to_tensors, learning_rate


def _trainer(dataset: EpisodeDataset, run: Path, **overrides: object) -> Trainer:
    return Trainer(preset("tiny", **overrides), run, dataset=dataset, progress=False)  # type: ignore[arg-type]


def test_losses_fall(tiny_maze: EpisodeDataset, tmp_path: Path) -> None:
    """The reconstruction loss falls in every run; the TD loss, whose bootstrapped
    targets move as q is learned, falls on average over three seeds (in one run of 150
    steps it may rise for a while: seed 0 goes 0.0022 → 0.0029 → 0.0023)."""
    first, last = [], []
    for seed in range(3):
        trainer = _trainer(
            tiny_maze,
            tmp_path / f"run{seed}",
            steps=150,
            warmup_steps=5,
            lr=1e-3,
            batch_size=16,
            seed=seed,
        )
        losses = [trainer.train_step() for _ in range(150)]

        def mean(key: str, part: list[dict[str, float]]) -> float:
            return float(np.mean([x[key] for x in part]))

        assert mean("recon_action", losses[-10:]) < 0.85 * mean("recon_action", losses[:10])
        assert all(np.isfinite(x["td"]) and np.isfinite(x["loss"]) for x in losses)
        first.append(mean("td", losses[:10]))
        last.append(mean("td", losses[-10:]))
    assert np.mean(last) < 0.75 * np.mean(first)


@pytest.mark.parametrize("design", ["causal", "paper", "iql"])
def test_every_value_design_trains(tiny_maze: EpisodeDataset, tmp_path: Path, design: str) -> None:
    trainer = _trainer(tiny_maze, tmp_path / design, value_design=design)
    before = [p.detach().clone() for p in trainer.model.value_head.parameters()]
    summary = trainer.train()
    assert summary["steps"] == 6 and np.isfinite(summary["final"]["td"])
    after = list(trainer.model.value_head.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))


def test_value_options_train_and_report_calibration(
    tiny_maze: EpisodeDataset, tmp_path: Path
) -> None:
    trainer = _trainer(tiny_maze, tmp_path / "v", value_end="episode", value_mc_floor=True)
    summary = trainer.train()
    check = summary["value_check"]
    assert check["steps"] > 0 and np.isfinite(check["mean_q_minus_return"])
    assert -1.0 <= check["spearman"] <= 1.0
    saved = json.loads((tmp_path / "v" / "train_summary.json").read_text())
    assert saved["value_check"] == pytest.approx(check)
    mtm = _trainer(tiny_maze, tmp_path / "m", method="mtm").train()
    assert mtm["value_check"] == {}


def test_resume_gives_identical_weights(tiny_maze: EpisodeDataset, tmp_path: Path) -> None:
    straight = _trainer(tiny_maze, tmp_path / "straight")
    straight.train()
    interrupted = _trainer(tiny_maze, tmp_path / "resumed")
    interrupted.train(until=3)
    assert interrupted.step == 3
    resumed = _trainer(tiny_maze, tmp_path / "resumed")
    resumed.train(resume=True)
    a = load_file(str(tmp_path / "straight/checkpoints/step_00000006/weights.safetensors"))
    b = load_file(str(tmp_path / "resumed/checkpoints/step_00000006/weights.safetensors"))
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    oa = load_file(str(tmp_path / "straight/checkpoints/step_00000006/optimizer.safetensors"))
    ob = load_file(str(tmp_path / "resumed/checkpoints/step_00000006/optimizer.safetensors"))
    assert all(torch.equal(oa[k], ob[k]) for k in oa)
    rows_a = (tmp_path / "straight/metrics.csv").read_text().splitlines()
    rows_b = (tmp_path / "resumed/metrics.csv").read_text().splitlines()
    assert [r.split(",")[:7] for r in rows_a] == [r.split(",")[:7] for r in rows_b]


@pytest.mark.parametrize("method", ["doctor", "dt"])
def test_a_fresh_trainer_replays_what_training_drew(
    tiny_maze: EpisodeDataset, tmp_path: Path, method: str
) -> None:
    """``Trainer.draw`` is what a step learns from: ``n`` calls on a fresh trainer leave
    both streams where ``n`` training steps left them (batch_stream.py relies on it)."""
    trained = _trainer(tiny_maze, tmp_path / "trained", method=method)
    trained.train(until=4)
    fresh = _trainer(tiny_maze, tmp_path / "fresh", method=method)
    draws = [fresh.draw() for _ in range(4)]
    assert fresh.sampler.state_dict() == trained.sampler.state_dict()
    assert fresh.mask_rng.bit_generator.state == trained.mask_rng.bit_generator.state
    again = _trainer(tiny_maze, tmp_path / "again", method=method)
    for windows, mask in draws:
        windows_again, mask_again = again.draw()
        assert np.array_equal(mask, mask_again)
        assert all(np.array_equal(windows[k], windows_again[k]) for k in windows)


def test_run_folder_contents(tiny_maze: EpisodeDataset, tmp_path: Path) -> None:
    run = tmp_path / "run"
    _trainer(tiny_maze, run).train()
    assert (run / "checkpoints" / "LATEST").read_text().strip() == "step_00000006"
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [
        "LATEST",
        "step_00000003",
        "step_00000006",
    ]
    assert sorted(p.name for p in (run / "checkpoints" / "step_00000006").iterdir()) == [
        "optimizer.safetensors",
        "state.json",
        "weights.safetensors",
    ]
    config = TrainConfig.load(run / "config.json")
    assert config.to_dict() == preset("tiny").to_dict()
    dataset = json.loads((run / "dataset.json").read_text())
    assert dataset["content_hash"] == tiny_maze.content_hash()
    norm = json.loads((run / "normalization.json").read_text())
    assert len(norm["state_mean"]) == 4 and norm["return_scale"] > 0
    assert not list(run.rglob("*.pt")) and not list(run.rglob("*.pkl"))


def test_existing_run_needs_resume_and_same_config(
    tiny_maze: EpisodeDataset, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    _trainer(tiny_maze, run).train()
    with pytest.raises(FileExistsError, match="--resume"):
        _trainer(tiny_maze, run).train()
    with pytest.raises(ValueError, match="differs"):
        _trainer(tiny_maze, run, batch_size=4).train(resume=True)
    # The error names what differs (a --seed or --task given to --resume is not ignored).
    with pytest.raises(ValueError, match=r"seed: 0 in the run, 7 asked"):
        _trainer(tiny_maze, run, seed=7).train(resume=True)


def test_learning_rate_schedule() -> None:
    config = preset("tiny", steps=100, warmup_steps=10)
    rates = [learning_rate(config, s) for s in range(100)]
    assert rates[0] == pytest.approx(config.lr / 10) and rates[9] == pytest.approx(config.lr)
    assert all(a >= b for a, b in itertools.pairwise(rates[10:]))
    assert rates[-1] == pytest.approx(config.lr * config.lr_floor, rel=0.05)


def test_presets() -> None:
    paper = preset("paper", task="hopper-medium")
    assert (paper.model.width, paper.model.encoder_layers, paper.model.decoder_layers) == (
        512,
        2,
        1,
    )
    assert (
        paper.batch_size,
        paper.steps,
        paper.resolved_context(),
        paper.resolved_expectile(),
    ) == (1024, 140_000, 4, 0.7)
    assert preset("paper", task="maze2d-umaze").resolved_context() == 10
    assert preset("paper", task="pen-cloned").resolved_expectile() == 0.8
    with pytest.raises(ValueError):
        preset("huge")
    assert TrainConfig.from_dict(paper.to_dict()) == paper


def test_ema_target_runs_in_eval_mode(tiny_maze: EpisodeDataset, tmp_path: Path) -> None:
    """The bootstrap pass draws no dropout: the target is in eval mode, before and after
    training steps, and two of its passes over one batch agree exactly (tiny: dropout 0.1)."""
    trainer = _trainer(tiny_maze, tmp_path / "run")
    assert trainer.config.model.dropout > 0
    assert trainer.target is not None
    for _ in range(2):
        trainer.train_step()
        assert trainer.model.training
        assert not any(m.training for m in trainer.target.modules())
    batch = batch_to_tensors(trainer.sampler.sample(8), trainer.normalization)
    with torch.no_grad():
        args = (batch["states"], batch["actions"], batch["timesteps"])
        first = trainer.target.value_inputs(None, *args)
        second = trainer.target.value_inputs(None, *args)
    torch.testing.assert_close(first, second, rtol=0, atol=0)


@pytest.mark.parametrize("td_steps", [1, 6])
def test_q_is_trained_at_the_position_the_double_check_reads(
    tiny_maze: EpisodeDataset, tmp_path: Path, td_steps: int
) -> None:
    """The double check reads q at the window's last position. In a training batch,
    every window whose episode goes on after it gets a TD gradient there (before 0.4 only
    windows that ended their episode did, with the bare reward as target), for a one-step
    and an n-step target."""
    trainer = _trainer(tiny_maze, tmp_path / "run", batch_size=64, td_steps=td_steps)
    model = trainer.model
    assert isinstance(model, Doctor) and trainer.target is not None
    batch = batch_to_tensors(trainer.sampler.sample(64), trainer.normalization)
    goes_on = batch["next_mask"][:, -1] & ~batch["episode_ends"][:, -1]
    assert goes_on.sum() >= 32
    seen: list[torch.Tensor] = []
    hook = model.value_head.q1.register_forward_hook(lambda m, args, out: seen.append(args[0]))
    visible = torch.from_numpy(inference_view(trainer.context, 2))
    losses = joint_loss(model, trainer.target, batch, visible, trainer.config, 0.7)
    hook.remove()
    (grad,) = torch.autograd.grad(losses["td"], seen[0])  # q's input, (B, K, width + act)
    last = grad[:, -1].abs().sum(-1)
    assert bool((last[goes_on] > 0).all())


def test_a_td_chain_past_every_episode_is_the_monte_carlo_return(
    tiny_maze: EpisodeDataset, tmp_path: Path
) -> None:
    """With ``td_steps`` ≥ the longest episode, every target is the data's return-to-go:
    the TD loss does not move with the EMA target's value head and equals the expectile
    loss of q against the scaled return-to-go. With one step it does move."""
    longest = int(tiny_maze.episode_lengths.max())
    for steps, moves in ((longest, False), (1, True)):
        trainer = _trainer(tiny_maze, tmp_path / f"n{steps}", batch_size=32, td_steps=steps)
        assert trainer.target is not None
        batch = batch_to_tensors(trainer.sampler.sample(32), trainer.normalization)
        config, target = trainer.config, trainer.target
        trainer.model.eval()  # no dropout: the two losses differ only by the target
        visible = torch.from_numpy(inference_view(trainer.context, 2))
        if steps == longest:
            mask = batch["mask"]
            assert batch["ahead_episode_ends"][mask].all()
            torch.testing.assert_close(batch["ahead_rewards"][mask], batch["returns_to_go"][mask])
        before = joint_loss(trainer.model, target, batch, visible, config, 0.7)["td"]
        with torch.no_grad():
            for parameter in target.value_head.parameters():
                parameter.add_(1.0)
        after = joint_loss(trainer.model, target, batch, visible, config, 0.7)["td"]
        assert bool(before != after) is moves


@pytest.mark.parametrize("recon_loss", ["all", "masked"])
def test_reconstruction_counts_every_valid_token_by_default(
    tiny_maze: EpisodeDataset, tmp_path: Path, recon_loss: str
) -> None:
    """MTM's loss: the MSE over all valid tokens, visible ones included; "masked" keeps
    the masked ones only. Checked against a by-hand computation on one batch."""
    trainer = _trainer(tiny_maze, tmp_path / recon_loss, recon_loss=recon_loss)
    assert trainer.target is not None
    assert preset("tiny").experimental.recon_loss == "all"
    batch = batch_to_tensors(trainer.sampler.sample(16), trainer.normalization)
    context = trainer.context
    visible = torch.from_numpy(inference_view(context, 2))
    model = trainer.model
    assert isinstance(model, Doctor)
    model.eval()
    with torch.no_grad():
        losses = joint_loss(model, trainer.target, batch, visible, trainer.config, 0.7)
        recon = model.transformer(
            batch["returns_to_go"], batch["states"], batch["actions"], batch["timesteps"], visible
        )
    counted = torch.ones(context, 3)
    if recon_loss == "masked":
        counted.view(-1)[visible] = 0.0
    weight = batch["mask"].float()[:, :, None] * counted  # (B, K, modality)
    error = (recon["states"] - batch["states"]).square().mean(-1)
    expected = (error * weight[:, :, 1]).sum() / weight[:, :, 1].sum()
    torch.testing.assert_close(losses["recon_state"], expected)
    # the visible states are reconstructed well but not perfectly: they count for "all"
    visible_states = weight[:, :3, 1].sum()
    assert (visible_states > 0) == (recon_loss == "all")


@pytest.mark.parametrize("method", ["doctor", "mtm"])
def test_recon_weights_scale_each_reconstruction_term(
    tiny_maze: EpisodeDataset, tmp_path: Path, method: str
) -> None:
    """``recon_weights`` (returns, states, actions) weight the three terms of Eq. 6; the
    default (1, 1, 1) is their plain sum, (0, 0, 1) trains on the actions alone."""
    losses = {}
    for weights in ((1.0, 1.0, 1.0), (0.0, 0.0, 1.0), (0.5, 2.0, 3.0)):
        trainer = _trainer(
            tiny_maze, tmp_path / f"{method}{weights}", method=method, recon_weights=weights
        )
        batch = batch_to_tensors(trainer.sampler.sample(16), trainer.normalization)
        visible = torch.from_numpy(inference_view(trainer.context, 2))
        trainer.model.eval()
        with torch.no_grad():
            losses[weights] = trainer.method.loss(
                trainer.model,
                trainer.target,
                batch,
                trainer.config,
                StepInputs(trainer.normalization, visible),
            )
    assert preset("tiny").recon_weights == (1.0, 1.0, 1.0)
    parts = losses[(1.0, 1.0, 1.0)]
    td = parts["td"] * preset("tiny").td_weight
    recon = [parts["recon_return"], parts["recon_state"], parts["recon_action"]]
    assert min(float(r) for r in recon) > 0
    for weights, got in losses.items():
        # the same batch and initialisation give the same terms; only their sum changes
        torch.testing.assert_close(got["recon_state"], parts["recon_state"])
        expected = sum(w * r for w, r in zip(weights, recon, strict=True)) + td
        torch.testing.assert_close(got["loss"], expected)
    assert float(losses[(0.0, 0.0, 1.0)]["loss"] - td) == pytest.approx(float(recon[2]))


def test_config_checks_mask_settings_and_refuses_retired_fields() -> None:
    with pytest.raises(ValueError, match="keep ratios in"):
        preset("tiny", mask_ratios=(0.0, 0.5))
    with pytest.raises(ValueError, match="mask_mode_weights"):
        preset("tiny", mask_mode_weights=(0.5, 0.5))
    with pytest.raises(ValueError, match="recon_loss must be"):
        preset("tiny", recon_loss="visible")
    for bad in ((1.0, 1.0), (-1.0, 1.0, 1.0), (0.0, 0.0, 0.0), (1.0, float("nan"), 1.0)):
        with pytest.raises(ValueError, match=r"recon_weights must be .*\(returns, states"):
            preset("tiny", recon_weights=bad)
    old = preset("tiny").to_dict() | {"inference_mask_prob": 0.5}
    with pytest.raises(ValueError, match=r"inference_mask_prob.*older doctor-rl"):
        TrainConfig.from_dict(old)
    config = preset("tiny", mask_mode_weights=(0.2, 0.1, 0.7))
    assert TrainConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config


def test_every_method_shares_one_discount() -> None:
    """Same token and γ for every method (METHOD.md §2): γ = 1 unless overridden."""
    for name in ("paper", "cpu", "tiny"):
        assert {preset(name, method=m).discount for m in ("doctor", "mtm", "dt")} == {1.0}
    assert {preset("cpu", method=m, discount=0.99).discount for m in ("doctor", "dt")} == {0.99}


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("value_design", "typo", "value_design must be one of causal, paper, iql"),
        ("value_end", "never", "value_end must be one of episode, termination"),
        ("steps", 0, "steps must be a positive integer"),
        ("steps", -5, "steps must be a positive integer"),
        ("batch_size", 0, "batch_size must be a positive integer"),
        ("threads", 0, "threads must be a positive integer"),
        ("lr", float("nan"), "lr must be a finite positive number"),
        ("discount", float("nan"), "discount must be in"),
        ("expectile", 1.5, r"expectile must be in \(0, 1\)"),
        ("keep_checkpoints", -1, r"keep_checkpoints must be 0 \(keep all\) or a positive"),
        ("keep_checkpoints", 2.5, r"keep_checkpoints must be 0 \(keep all\) or a positive"),
    ],
)
def test_config_refuses_bad_values_where_it_is_built(
    field: str, value: object, message: str
) -> None:
    """Validated once, at construction: presets, config.json files and the CLI alike."""
    with pytest.raises(ValueError, match=message):
        preset("tiny", **{field: value})
    # From JSON, the type check may answer first ("lr must be a finite number, got NaN").
    data = preset("tiny").to_dict()
    if field in RUNTIME_FIELDS:  # in config.json these sit in "runtime"
        data["runtime"][field] = value
        where = rf"config: runtime: (runtime\.)?{field} must be"
    elif field in EXPERIMENTAL_FIELDS:  # and these in "experimental"
        data["experimental"][field] = value
        where = rf"config: experimental: {field} must be"
    else:
        data[field] = value
        where = rf"config: {field} must be"
    with pytest.raises(ValueError, match=where):
        TrainConfig.from_dict(data)


@pytest.mark.parametrize(
    "option", ["--value-design", "--td-steps", "--value-end", "--mc-floor", "--order-weight"]
)
def test_train_does_not_expose_the_research_knobs(tmp_path: Path, option: str) -> None:
    """Issue 41 item 3: the research knobs (TrainConfig.experimental) are options of the
    ``experiment`` commands only; ``train``, the product command, does not take them."""
    from typer.testing import CliRunner

    from doctor_rl.cli import app

    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["train", "--preset", "tiny", option, "1", "--out", str(out)])
    assert result.exit_code == 2 and "No such option" in result.output, result.output
    assert not out.exists()


def test_a_config_written_before_0_4_reads_its_research_knobs_into_experimental() -> None:
    """0.3's config.json has value_design, td_steps, … at the top level: they are read
    into ``experimental``, and a record with one in both places is refused."""
    from doctor_rl.core.records import RecordError

    old = preset("tiny").to_dict()
    research = old.pop("experimental")
    old.update(research | {"td_steps": 3, "value_end": "termination"})
    config = TrainConfig.from_dict(old)
    assert (config.experimental.td_steps, config.experimental.value_end) == (3, "termination")
    assert config.to_dict()["experimental"]["td_steps"] == 3 and "td_steps" not in config.to_dict()
    with pytest.raises(
        RecordError, match=r"td_steps is given at the top level and an? experimental"
    ):
        TrainConfig.from_dict({**preset("tiny").to_dict(), "td_steps": 3})


def test_a_run_keeps_its_newest_checkpoints_and_no_interrupted_save(
    tmp_path: Path, tiny_maze: EpisodeDataset
) -> None:
    """The tiny preset kept every checkpoint (673 MB for 2000 steps); a killed save left
    its temporary folder for good."""
    run = tmp_path / "run"
    trainer = Trainer(
        preset("tiny", steps=12, checkpoint_every=2, keep_checkpoints=2),
        run,
        dataset=tiny_maze,
        progress=False,
    )
    trainer.train()
    assert sorted(p.name for p in (run / "checkpoints").glob("step_*")) == [
        "step_00000010",
        "step_00000012",
    ]
    (run / "checkpoints" / ".step_00000014.tmp").mkdir()  # a save killed mid-write
    resumed = Trainer(
        preset("tiny", steps=14, checkpoint_every=2, keep_checkpoints=2),
        run,
        dataset=tiny_maze,
        progress=False,
    )
    resumed.train(resume=True)
    names = sorted(p.name for p in (run / "checkpoints").iterdir())
    assert names == ["LATEST", "step_00000012", "step_00000014"]
    everything = tmp_path / "all"
    Trainer(
        preset("tiny", steps=6, checkpoint_every=2, keep_checkpoints=0),
        everything,
        dataset=tiny_maze,
        progress=False,
    ).train()
    assert len(list((everything / "checkpoints").glob("step_*"))) == 3


def test_a_finished_run_is_reused_only_for_its_own_config(
    tiny_maze: EpisodeDataset, tmp_path: Path
) -> None:
    """Experiments reuse a finished run folder; one trained with another config used to
    be taken as it was, silently."""
    from doctor_rl.train import train_or_reuse

    config = preset("tiny")
    Trainer(config, tmp_path / "run", dataset=tiny_maze, progress=False).train()
    assert train_or_reuse(preset("tiny", threads=1), tmp_path / "run", tiny_maze, False) == 0.0
    other = preset("tiny", recon_weights=(0.0, 0.0, 1.0))
    with pytest.raises(
        ValueError, match=r"another config \(recon_weights: \(1.0, 1.0, 1.0\) there"
    ):
        train_or_reuse(other, tmp_path / "run", tiny_maze, False)


def test_the_split_backward_gives_the_gradient_of_the_sum(
    tiny_maze: EpisodeDataset, tmp_path: Path
) -> None:
    """Doctor's backward takes the TD and reconstruction gradients apart (to log the TD
    share); summed, they are the gradient of ``loss`` itself."""
    trainer = _trainer(tiny_maze, tmp_path / "run", batch_size=32)
    model, method = trainer.model, trainer.method
    batch = batch_to_tensors(trainer.sampler.sample(32), trainer.normalization)
    visible = torch.from_numpy(inference_view(trainer.context, 2))
    model.eval()  # no dropout: the two passes below see the same network

    def loss() -> dict[str, torch.Tensor]:
        return method.loss(
            model, trainer.target, batch, trainer.config, StepInputs(trainer.normalization, visible)
        )

    model.zero_grad(set_to_none=True)
    logged = method.backward(loss(), model)
    split = [p.grad.clone() for p in model.parameters() if p.grad is not None]
    model.zero_grad(set_to_none=True)
    loss()["loss"].backward()
    whole = [p.grad for p in model.parameters() if p.grad is not None]
    assert len(split) == len(whole) > 0
    for a, b in zip(split, whole, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)
    assert 0.0 < logged["td_share_grad"] < 1.0


def test_the_td_term_shapes_the_transformer_in_return_std_units(
    tiny_maze: EpisodeDataset, tmp_path: Path
) -> None:
    """METHOD.md §4 item 4. In return-scale units (0.3) the TD term is a vanishing part of
    the loss and of the transformer's gradient; in the default units (standard deviations
    of the return-to-go) a real part of the gradient (tiny maze, 20 steps, with 0.3's
    one-step target: 0.8% against 18%). Both shares are logged in metrics.csv."""
    shares = {}
    for unit in ("none", "return_std"):
        trainer = _trainer(
            tiny_maze,
            tmp_path / unit,
            td_normalization=unit,
            td_weight=1.0,
            steps=20,
            td_steps=1,
        )
        trainer.train()
        with (tmp_path / unit / "metrics.csv").open() as f:
            rows = list(csv.DictReader(f))
        assert len(rows) == 20
        shares[unit] = {
            key: float(np.mean([float(row[key]) for row in rows]))
            for key in ("td_share_loss", "td_share_grad")
        }
    assert preset("tiny").td_normalization == "return_std"
    assert shares["none"]["td_share_loss"] < 0.01 and shares["none"]["td_share_grad"] < 0.05
    assert shares["return_std"]["td_share_loss"] > 0.01
    assert shares["return_std"]["td_share_grad"] > 0.1
    with pytest.raises(
        ValueError, match="td_normalization must be one of none, return_std, reward"
    ):
        preset("tiny", td_normalization="returns")
    with pytest.raises(ValueError, match="td_weight must be finite"):
        preset("tiny", td_weight=float("nan"))


def test_the_ordering_term_trains_the_return_tokens_effect_not_q(
    tiny_maze: EpisodeDataset, tmp_path: Path
) -> None:
    """Issue 38 item 6(b): with ``order_weight`` > 0 the value head's gradient is the
    same as without it (q is held fixed in that term) while the transformer's changes,
    and a step down the term's gradient lowers it (actions proposed under a raised return
    token get a higher q relative to the data token's). Off, it draws no random numbers."""
    from doctor_rl.doctor.network import order_loss

    grads = {}
    for weight in (0.0, 1.0):
        trainer = _trainer(tiny_maze, tmp_path / f"w{weight}", batch_size=32, order_weight=weight)
        trainer.model.eval()  # no dropout: the two runs differ only by the term
        batch = batch_to_tensors(trainer.sampler.sample(32), trainer.normalization)
        visible = torch.from_numpy(inference_view(trainer.context, 2))
        method = trainer.method
        torch.manual_seed(5)
        state = torch.get_rng_state()
        losses = method.loss(
            trainer.model,
            trainer.target,
            batch,
            trainer.config,
            StepInputs(trainer.normalization, visible),
        )
        assert ("order_term" in losses) is (weight > 0)
        assert torch.equal(torch.get_rng_state(), state) is (weight == 0)
        trainer.model.zero_grad()
        method.backward(losses, trainer.model)
        grads[weight] = {
            n: p.grad.clone() for n, p in trainer.model.named_parameters() if p.grad is not None
        }
    for name, grad in grads[0.0].items():
        if name.startswith("value_head."):
            torch.testing.assert_close(grads[1.0][name], grad)
    moved = [
        n
        for n, g in grads[0.0].items()
        if n.startswith("transformer.") and not torch.allclose(grads[1.0][n], g)
    ]
    assert moved
    model, config = trainer.model, trainer.config
    unit = trainer.normalization.td_loss_unit("return_std") ** 0.5

    def term() -> torch.Tensor:
        torch.manual_seed(7)  # the same shifts every time
        recon = model.transformer(
            batch["returns_to_go"], batch["states"], batch["actions"], batch["timesteps"], visible
        )
        latents = model.value_inputs(recon, batch["states"], batch["actions"], batch["timesteps"])
        return order_loss(model, recon, latents, batch, visible, config, unit)

    before = term()
    shared = list(model.transformer.parameters())
    step = torch.autograd.grad(before, shared, allow_unused=True)
    with torch.no_grad():
        for p, g in zip(shared, step, strict=True):
            if g is not None:
                p.sub_(0.5 * g)
    assert float(term().detach()) < float(before.detach())
    for bad, message in (
        ({"order_weight": -1.0}, "order_weight"),
        ({"order_noise": 0.0}, "order_noise"),
    ):
        with pytest.raises(ValueError, match=message):
            preset("tiny", **bad)
