"""The masked trajectory model and the two value-head requirements (METHOD.md §4)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from doctor_rl.config import ModelConfig
from doctor_rl.doctor import Doctor
from doctor_rl.model import ACTION, RETURN, STATE, inference_view, sample_training_mask, token_index

K, OBS, ACT = 6, 4, 2


def _doctor(design: str = "causal") -> Doctor:
    torch.manual_seed(0)
    config = ModelConfig(
        width=32, encoder_layers=1, decoder_layers=1, heads=2, dropout=0.0, value_width=32
    )
    return Doctor(OBS, ACT, K, config, design).eval()  # type: ignore[arg-type]


def _inputs(batch: int = 3, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    returns = torch.randn(batch, K, generator=g)
    states = torch.randn(batch, K, OBS, generator=g)
    actions = torch.rand(batch, K, ACT, generator=g) * 2 - 1
    timesteps = torch.arange(K).repeat(batch, 1) + 5
    return returns, states, actions, timesteps


def test_forward_shapes_and_action_bounds() -> None:
    doctor = _doctor()
    returns, states, actions, timesteps = _inputs()
    out = doctor.transformer(returns, states, actions, timesteps, torch.tensor([0, 1, 4]))
    assert out["returns"].shape == (3, K)
    assert out["states"].shape == (3, K, OBS)
    assert out["actions"].shape == (3, K, ACT) and out["actions"].abs().max() <= 1
    assert out["latents"].shape == (3, K, 3, 32)
    assert doctor.transformer.value_latents(states, actions, timesteps).shape == (3, K, 32)


def test_masked_tokens_do_not_reach_the_encoder() -> None:
    doctor = _doctor()
    returns, states, actions, timesteps = _inputs()
    visible = torch.from_numpy(inference_view(K, 2))
    base = doctor.transformer(returns, states, actions, timesteps, visible)["actions"]
    changed = actions.clone()
    changed[:, 2:] = -changed[:, 2:]  # current and future actions are masked
    again = doctor.transformer(returns, states, changed, timesteps, visible)["actions"]
    torch.testing.assert_close(base, again)


def test_inference_view() -> None:
    visible = set(inference_view(K, 2).tolist())
    for t in range(K):
        assert (token_index(t, RETURN) in visible) == (t <= 2)
        assert (token_index(t, STATE) in visible) == (t <= 2)
        assert (token_index(t, ACTION) in visible) == (t < 2)


def test_training_masks() -> None:
    rng = np.random.default_rng(0)
    ratios = (0.6, 0.9, 1.0)
    for _ in range(200):
        visible = sample_training_mask(rng, K, ratios, 0.5)
        assert visible.size >= 1 and np.all(np.diff(visible) > 0) and visible.max() < 3 * K
    only_full = [sample_training_mask(rng, K, (1.0,), 0.0).size for _ in range(20)]
    assert only_full == [1] * 20


def _values(
    doctor: Doctor,
    returns: torch.Tensor,
    states: torch.Tensor,
    actions: torch.Tensor,
    timesteps: torch.Tensor,
    position: int,
    candidate: torch.Tensor,
) -> torch.Tensor:
    with torch.no_grad():
        return doctor.candidate_values(returns, states, actions, timesteps, position, candidate)


@pytest.mark.parametrize("design", ["causal", "iql"])
def test_changing_the_return_token_leaves_q_unchanged(design: str) -> None:
    doctor = _doctor(design)
    returns, states, actions, timesteps = _inputs()
    candidate = torch.rand(3, ACT) * 2 - 1
    q = _values(doctor, returns, states, actions, timesteps, 3, candidate)
    other_returns = returns + torch.randn_like(returns) * 5
    q_other = _values(doctor, other_returns, states, actions, timesteps, 3, candidate)
    torch.testing.assert_close(q, q_other, rtol=0, atol=1e-6)
    # ... while the action it is asked about does matter.
    assert not torch.allclose(
        q, _values(doctor, returns, states, actions, timesteps, 3, -candidate)
    )


def test_paper_literal_head_does_see_the_return_token() -> None:
    """The ablation design violates requirement 1: the test above has teeth."""
    doctor = _doctor("paper")
    returns, states, actions, timesteps = _inputs()
    candidate = torch.rand(3, ACT) * 2 - 1
    q = _values(doctor, returns, states, actions, timesteps, 3, candidate)
    q_other = _values(doctor, returns + 5.0, states, actions, timesteps, 3, candidate)
    assert not torch.allclose(q, q_other, atol=1e-4)


@pytest.mark.parametrize("position", [0, 2, K - 1])
def test_changing_the_future_leaves_q_at_t_unchanged(position: int) -> None:
    doctor = _doctor()
    returns, states, actions, timesteps = _inputs()
    candidate = torch.rand(3, ACT) * 2 - 1
    q = _values(doctor, returns, states, actions, timesteps, position, candidate)
    future_states, future_actions = states.clone(), actions.clone()
    future_states[:, position + 1 :] += 3.0
    future_actions[:, position:] = -future_actions[:, position:]
    q_future = _values(
        doctor, returns, future_states, future_actions, timesteps, position, candidate
    )
    torch.testing.assert_close(q, q_future, rtol=0, atol=1e-6)
    # Training sees the same view: the latent of every step t ignores steps after t.
    latents = doctor.transformer.value_latents(states, actions, timesteps)
    latents_future = doctor.transformer.value_latents(future_states, future_actions, timesteps)
    torch.testing.assert_close(
        latents[:, : position + 1], latents_future[:, : position + 1], rtol=0, atol=1e-6
    )
    if position > 0:  # ... and the past does matter.
        past = states.clone()
        past[:, 0] += 3.0
        assert not torch.allclose(
            q, _values(doctor, returns, past, actions, timesteps, position, candidate)
        )
