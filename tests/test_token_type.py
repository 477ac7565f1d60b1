"""One return-token type (issue 41 item 2): ``doctor_rl.data.return_token`` is the only
place a return is scaled, fed as a token, bounded or clipped; one policy type answers
``Agent.policy(target_return=…)`` for every method, and options a method does not use
are refused."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from doctor_rl.agent import Agent
from doctor_rl.cli import app
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.return_token import ReturnToken, token_factor
from doctor_rl.history import Policy
from doctor_rl.methods import preset
from doctor_rl.train import Trainer

SRC = Path(__file__).resolve().parents[1] / "src" / "doctor_rl"
SCALING = re.compile(r"[/*]=?\s*[\w.]*return_scale\b|\breturn_scale\s*[/*]|token_factor\(")


def test_a_return_is_scaled_in_one_module_only() -> None:
    found = [
        f"{path.relative_to(SRC)}:{number}: {line.strip()}"
        for path in sorted(SRC.rglob("*.py"))
        if path.name != "return_token.py"
        for number, line in enumerate(path.read_text().splitlines(), start=1)
        if SCALING.search(line) and not line.lstrip().startswith("#")
    ]
    assert not found, "\n".join(found)


def test_the_token_scales_feeds_bounds_and_clips() -> None:
    token = ReturnToken(scale=200.0, horizon=10, low=-5.0, high=100.0)
    returns = np.array([50.0, 400.0])
    assert np.array_equal(token.unscaled(token.scaled(returns)), returns)
    assert np.allclose(token.fed(returns, np.array([0, 5])), [50.0, 800.0])
    low, high = token.bounds(returns)  # type: ignore[misc]
    assert list(low) == [-5.0, -5.0] and list(high) == [100.0, 400.0]
    # at t = 5 the average token is twice the return-to-go: 60 → 120 > 100 is clipped
    clipped = token.clip(np.array([60.0, 60.0]), np.array(5), (low, high))
    assert np.allclose(clipped, [50.0, 60.0])
    assert token_factor(np.array(5), None) == 1.0
    assert ReturnToken(scale=1.0).bounds(returns) is None  # a run from before 0.2


@pytest.fixture(scope="module")
def runs(tiny_maze: EpisodeDataset, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("runs")
    for method in ("doctor", "mtm", "dt"):
        Trainer(
            preset("tiny", method=method), root / method, dataset=tiny_maze, progress=False
        ).train()
    return {m: root / m for m in ("doctor", "mtm", "dt")}


@pytest.mark.parametrize("method", ["doctor", "mtm", "dt"])
def test_one_policy_type_answers_every_method(
    runs: dict[str, Path], tiny_maze: EpisodeDataset, method: str
) -> None:
    policy = Agent.load(runs[method]).policy(target_return=20.0)
    assert isinstance(policy, Policy) and policy.target_return == 20.0
    action = policy.act(np.zeros(tiny_maze.obs_dim, dtype=np.float32))
    assert action.shape == (tiny_maze.act_dim,)
    policy.observe(1.5)
    assert policy.target_return == pytest.approx(18.5)
    assert (policy.last_value is None) == (method != "doctor")


@pytest.mark.parametrize("method", ["mtm", "dt"])
def test_double_check_options_are_refused_by_a_method_without_a_value_head(
    runs: dict[str, Path], method: str
) -> None:
    with pytest.raises(ValueError, match=rf"method '{method}' has no value head.*num_candidates"):
        Agent.load(runs[method]).policy(target_return=20.0, num_candidates=8)
    result = CliRunner().invoke(
        app, ["eval", str(runs[method]), "--target-return", "20", "--num-candidates", "8"]
    )
    assert result.exit_code == 2
    assert f"is a {method} run: it has no value head" in result.output
    assert "--num-candidates" in result.output
