"""Damaged, edited and mixed-up run folders are refused in one line that names the file
(and the field or tensor) before anything is built from them (issue 25, family 6)."""

from __future__ import annotations

import json
import os
import pickle
import re
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file
from typer.testing import CliRunner

from doctor_rl.agent import Agent
from doctor_rl.cli import app
from doctor_rl.core.records import RecordError
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.recorded import RECORDED_BUILDS
from doctor_rl.methods import preset
from doctor_rl.train import Trainer

STEP = "checkpoints/step_00000006"
WEIGHTS = f"{STEP}/weights.safetensors"
OPTIMIZER = f"{STEP}/optimizer.safetensors"


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory, tiny_maze: EpisodeDataset) -> Path:
    run = tmp_path_factory.mktemp("run") / "run"
    Trainer(preset("tiny"), run, dataset=tiny_maze, progress=False).train()
    return run


@pytest.fixture()
def run(trained: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(trained, copy)
    return copy


def _edit_json(name: str, change: Callable[[dict], None]) -> Callable[[Path], None]:
    def edit(run: Path) -> None:
        payload = json.loads((run / name).read_text())
        change(payload)
        (run / name).write_text(json.dumps(payload))

    return edit


def _edit_tensors(name: str, change: Callable[[dict], None]) -> Callable[[Path], None]:
    def edit(run: Path) -> None:
        tensors = load_file(str(run / name))
        change(tensors)
        save_file(tensors, str(run / name))

    return edit


def _first(tensors: dict, dims: int = 2) -> str:
    return next(k for k in tensors if k.startswith("online.") and tensors[k].dim() == dims)


def _set(key: str, value: object) -> Callable[[dict], None]:
    return lambda payload: payload.__setitem__(key, value)


def _recorded_hopper_hash(payload: dict) -> None:
    payload["content_hash"] = next(
        b for b in RECORDED_BUILDS if b.task == "hopper-medium"
    ).content_hash


LOAD_CASES: dict[str, tuple[Callable[[Path], None], str]] = {
    "zero-byte weights": (lambda r: (r / WEIGHTS).write_bytes(b""), "not a readable safetensors"),
    "truncated weights": (
        lambda r: (r / WEIGHTS).write_bytes((r / WEIGHTS).read_bytes()[:300]),
        "not a readable safetensors",
    ),
    "random weights": (
        lambda r: (r / WEIGHTS).write_bytes(os.urandom(4096)),
        "not a readable safetensors",
    ),
    "pickled weights": (
        lambda r: (r / WEIGHTS).write_bytes(pickle.dumps({"online.x": [1.0]})),
        "not a readable safetensors",
    ),
    "missing tensor": (
        _edit_tensors(WEIGHTS, lambda t: t.pop(_first(t))),
        r"tensor 'online\..*' .*missing",
    ),
    "unknown tensor": (
        _edit_tensors(WEIGHTS, _set("online.extra", torch.zeros(2))),
        "'online.extra' is not part of the model",
    ),
    "wrong shape": (
        _edit_tensors(WEIGHTS, lambda t: t.__setitem__(_first(t), torch.zeros(3, 3))),
        r"has shape \(3, 3\), the model .* needs",
    ),
    "wrong dtype": (
        _edit_tensors(WEIGHTS, lambda t: t.__setitem__(_first(t), t[_first(t)].double())),
        "is torch.float64, the model needs torch.float32",
    ),
    "NaN weights": (
        _edit_tensors(WEIGHTS, lambda t: t[_first(t)].fill_(float("nan"))),
        "holds NaN or infinite values",
    ),
    "config: string for a number": (
        _edit_json("config.json", _set("lr", "fast")),
        r"config.json: lr must be a finite number",
    ),
    "config: model field of the wrong type": (
        _edit_json("config.json", lambda c: c["model"].__setitem__("width", "wide")),
        r"config.json: model: width must be an integer",
    ),
    "config: unknown model field": (
        _edit_json("config.json", lambda c: c["model"].__setitem__("depth", 3)),
        "model: unknown field depth",
    ),
    "config: model is null": (
        _edit_json("config.json", _set("model", None)),
        "model must be a JSON object",
    ),
    "config: a list": (lambda r: (r / "config.json").write_text("[1]"), "must hold a JSON object"),
    "config: invalid JSON": (
        lambda r: (r / "config.json").write_text("{"),
        r"config.json: not valid JSON",
    ),
    "config: heads do not divide width": (
        _edit_json("config.json", lambda c: c["model"].__setitem__("heads", 3)),
        "model.width .* must be a multiple of model.heads",
    ),
    "config: task of other sizes": (
        _edit_json("config.json", _set("task", "hopper-medium")),
        "config.json says the run trained on 'hopper-medium'",
    ),
    "config: task of the same sizes": (
        _edit_json("config.json", _set("task", "maze2d-umaze-dense")),
        "config.json says the run trained on 'maze2d-umaze-dense'",
    ),
    "dataset.json: a recorded build of another task": (
        _edit_json("dataset.json", _recorded_hopper_hash),
        "trained on the recorded hopper-medium dataset",
    ),
    "dataset.json: no hash": (
        _edit_json("dataset.json", lambda d: d.pop("content_hash")),
        "content_hash must be a sha256",
    ),
    "dataset.json missing": (lambda r: (r / "dataset.json").unlink(), "dataset.json: missing"),
    "normalization: wrong length": (
        _edit_json("normalization.json", lambda n: n.update(state_mean=[0.0], state_std=[1.0])),
        "state_mean has 1 entries, the task's observations have 4",
    ),
    "normalization: zero std": (
        _edit_json("normalization.json", lambda n: n.update(state_std=[0.0] * 4)),
        "state_std must be finite and positive",
    ),
    "normalization: string scale": (
        _edit_json("normalization.json", _set("return_scale", "big")),
        "return_scale must be a finite number",
    ),
    "normalization: unknown field": (
        _edit_json("normalization.json", _set("scale", 1.0)),
        "normalization.json: unknown field scale",
    ),
    "LATEST outside the run": (
        lambda r: (r / "checkpoints/LATEST").write_text("../../other/checkpoints/step_00000006\n"),
        "must name a checkpoint folder step_NNNNNNNN",
    ),
}


@pytest.mark.parametrize("case", sorted(LOAD_CASES))
def test_a_damaged_run_folder_is_refused_naming_the_file(run: Path, case: str) -> None:
    damage, message = LOAD_CASES[case]
    damage(run)
    with pytest.raises(RecordError, match=message):
        Agent.load(run)


def test_the_cli_refuses_a_damaged_run_in_one_line(run: Path) -> None:
    (run / WEIGHTS).write_bytes(pickle.dumps({"a": 1}))
    result = CliRunner().invoke(
        app, ["eval", str(run), "--target-return", "5", "--episodes", "1", "--quiet"]
    )
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "weights.safetensors" in lines[0]


RESUME_CASES: dict[str, tuple[Callable[[Path], None], str]] = {
    "optimizer file damaged": (
        lambda r: (r / OPTIMIZER).write_bytes(b"\x00" * 10),
        "optimizer.safetensors: not a readable safetensors",
    ),
    "optimizer state of another shape": (
        _edit_tensors(
            OPTIMIZER,
            lambda t: t.__setitem__(next(k for k in t if k.endswith("exp_avg")), torch.zeros(2)),
        ),
        "optimizer state does not fit the model",
    ),
    "state.json without optimizers": (
        _edit_json(f"{STEP}/state.json", lambda s: s.pop("optimizers")),
        "has no entry 'optimizers'",
    ),
    "state.json sampler state damaged": (
        _edit_json(f"{STEP}/state.json", _set("sampler_rng", "x")),
        "sampler or mask RNG state is damaged",
    ),
}


@pytest.mark.parametrize("case", sorted(RESUME_CASES))
def test_resume_refuses_a_damaged_checkpoint(
    run: Path, case: str, tiny_maze: EpisodeDataset
) -> None:
    damage, message = RESUME_CASES[case]
    damage(run)
    trainer = Trainer(preset("tiny", steps=9), run, dataset=tiny_maze, progress=False)
    with pytest.raises(RecordError, match=message):
        trainer.train(resume=True)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--task", "maze2d-medium"], "--task maze2d-medium .the run's: maze2d-umaze"),
        (["--seed", "5"], "--seed 5 .the run's: 0"),
        (["--method", "dt"], "--method dt .the run's: doctor"),
        (["--preset", "cpu"], "--preset cpu .the run's sizes are not its"),
        (["--mask-ratios", "1.0"], r"--mask-ratios \(1.0,\) .the run's: \(0.6, 0.7"),
        (["--recon-weights", "0,0,1"], r"--recon-weights \(0.0, 0.0, 1.0\) .the run's: \(1.0"),
    ],
)
def test_resume_refuses_options_that_contradict_the_run(
    run: Path, options: list[str], message: str
) -> None:
    """`train --resume` used to ignore them silently and go on training the old run."""
    result = CliRunner().invoke(app, ["train", "--resume", "--out", str(run), *options])
    assert result.exit_code == 2, result.output
    assert len(result.stderr.strip().splitlines()) == 1
    assert re.search(message, result.stderr), result.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--target-return", "1e308"], "target_return 1e+308 is far outside what maze2d-umaze"),
        (["--target-score", "-1e6"], "target_score -1e+06 (a return of"),
    ],
)
def test_eval_refuses_a_target_no_policy_comes_near(
    run: Path, args: list[str], message: str
) -> None:
    """1e308 drove MuJoCo unstable ("Nan, Inf or huge value in CTRL") (issue 40)."""
    result = CliRunner().invoke(app, ["eval", str(run), *args, "--episodes", "1", "--quiet"])
    assert result.exit_code == 2 and message in result.output, result.output
    assert Agent.load(run).task.check_target_return(-3 * 213.24) == -3 * 213.24  # 3x: allowed


def test_eval_refuses_a_negative_context_in_config_json(run: Path) -> None:
    """It reached torch.zeros during eval, as a traceback (issue 40 item 3)."""
    _edit_json("config.json", _set("context", -3))(run)
    result = CliRunner().invoke(app, ["eval", str(run), "--target-return", "1", "--quiet"])
    assert result.exit_code == 2, result.output
    assert "config.json: context must be an integer in [1, 4096], got -3" in result.output
