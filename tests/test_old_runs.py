"""Run folders written by doctor-rl 0.2.0 (``tests/fixtures/runs_v0_2_0``, made by
``tests/fixtures/make_runs_v0_2_0.py`` before the runtime settings moved into
``TrainConfig.runtime``) still load and act as they did (issue 24)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import doctor_rl
from doctor_rl.config import RuntimeConfig, TrainConfig

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "runs_v0_2_0"
EXPECTED = json.loads((FIXTURES / "expected.json").read_text())


@pytest.mark.parametrize("method", ["doctor", "dt"])
def test_a_0_2_0_run_folder_acts_as_it_did(method: str) -> None:
    agent = doctor_rl.load(FIXTURES / method)
    # δ as it was (0.4 moved the default from 5% to 50% of the data's best return; a
    # method without a value head refuses it): the same weights and settings act the same.
    check = {"return_window_fraction": 0.05} if method == "doctor" else {}
    action = agent.policy(target_return=50.0, seed=0, **check).act(
        np.asarray(EXPECTED["observation"], dtype=np.float32)
    )
    np.testing.assert_allclose(action, EXPECTED[method], rtol=0, atol=1e-6)


def test_a_flat_0_2_0_config_moves_its_runtime_settings_into_runtime(tmp_path: Path) -> None:
    old = json.loads((FIXTURES / "doctor" / "config.json").read_text())
    assert "threads" in old and "runtime" not in old  # the fixture is the old layout
    config = TrainConfig.load(FIXTURES / "doctor" / "config.json")
    assert config.runtime == RuntimeConfig(
        device="cpu", threads=None, bf16=False, checkpoint_every=3, keep_checkpoints=1,
        log_every=1, tensorboard=False,
    )  # fmt: skip
    assert config.batch_size == old["batch_size"] and config.model.width == old["model"]["width"]
    config.save(tmp_path / "config.json")
    saved = json.loads((tmp_path / "config.json").read_text())
    assert "threads" not in saved and saved["runtime"]["checkpoint_every"] == 3
    assert TrainConfig.load(tmp_path / "config.json") == config


def test_a_config_with_runtime_settings_in_both_places_is_refused(tmp_path: Path) -> None:
    data = TrainConfig().to_dict()
    data["threads"] = 2
    (tmp_path / "config.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"config.json: threads .* runtime"):
        TrainConfig.load(tmp_path / "config.json")
