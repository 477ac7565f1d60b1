"""Devices: a tiny run trained, resumed and evaluated on CUDA end to end where a GPU is
(issue 22), and a device this machine lacks refused in one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

import doctor_rl
from doctor_rl.cli import app
from doctor_rl.core.devices import torch_device
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.evaluate import evaluate
from doctor_rl.methods import preset
from doctor_rl.train import Trainer

NO_CUDA = (
    f"needs a CUDA GPU: this torch ({torch.__version__}) sees none "
    "(torch.cuda.is_available() is False)"
)


@pytest.mark.skipif(not torch.cuda.is_available(), reason=NO_CUDA)
@pytest.mark.parametrize("method", ["doctor", "dt"])
def test_tiny_run_trains_resumes_and_evaluates_on_cuda(
    tiny_maze: EpisodeDataset, tmp_path: Path, method: str
) -> None:
    config = preset("tiny", method=method, device="cuda", bf16=True)  # type: ignore[arg-type]
    run = tmp_path / "run"
    trainer = Trainer(config, run, dataset=tiny_maze, progress=False)
    assert next(trainer.model.parameters()).device.type == "cuda"
    trainer.train(until=3)
    resumed = Trainer(config, run, dataset=tiny_maze, progress=False)
    summary = resumed.train(resume=True)
    assert summary["steps"] == config.steps
    state = resumed.optimizers["transformer"].state
    assert all(
        v.device.type == "cuda"
        for entry in state.values()
        for v in entry.values()
        if torch.is_tensor(v) and v.dim()
    )
    agent = doctor_rl.load(run, device="cuda")
    assert next(agent.model.parameters()).device.type == "cuda"
    check = DoubleCheckConfig(num_candidates=4) if method == "doctor" else None
    result = evaluate(agent, 2.0, episodes=2, seed=0, double_check=check)
    assert np.isfinite(result.returns).all() and len(result.returns) == 2


def test_a_device_this_machine_lacks_is_refused_in_one_line(
    tmp_path: Path, minari_root: Path
) -> None:
    """Refused before any data is looked for: with an empty Minari folder the error is
    still the device's, not the missing dataset's (a clean CI machine has no data)."""
    with pytest.raises(ValueError, match="not a torch device"):
        torch_device("gpu")
    runner = CliRunner()
    bad = ["--device", "gpu"] if torch.cuda.is_available() else ["--device", "cuda"]
    run = tmp_path / "run"
    trained = runner.invoke(app, ["train", "--preset", "tiny", "--out", str(run), "--quiet", *bad])
    assert trained.exit_code == 2, trained.output
    # The device's own message, naming the option (checked before the config is built)
    assert f"error: --device '{bad[1]}'" in trained.output and "Traceback" not in trained.output
    assert not run.exists()
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="sees no CUDA GPU"):
            torch_device("cuda")
