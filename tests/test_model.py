"""The masked trajectory model and the two value-head requirements (METHOD.md §4)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from doctor_rl.config import ModelConfig
from doctor_rl.doctor.model import (
    ACTION,
    RETURN,
    STATE,
    autoregressive_view,
    inference_view,
    random_keep,
    sample_training_mask,
    token_index,
)
from doctor_rl.doctor.network import Doctor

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


def test_training_masks_are_valid_views() -> None:
    rng = np.random.default_rng(0)
    for weights in ((0.0, 0.0, 1.0), (0.2, 0.1, 0.7), (1.0, 0.0, 0.0)):
        for _ in range(200):
            visible = sample_training_mask(rng, K, (0.6, 0.9, 1.0), weights)
            assert visible.size >= 1 and np.all(np.diff(visible) > 0) and visible.max() < 3 * K


@pytest.mark.parametrize("ratio", [0.5, 0.6, 0.85, 1.0])
def test_keep_fraction_matches_the_ratio(ratio: float) -> None:
    """A ratio is the share of tokens KEPT (MTM), not the share masked."""
    rng = np.random.default_rng(1)
    for context in (4, 10, 12):
        kept = [random_keep(rng, context, ratio).sum() for _ in range(50)]
        assert set(kept) == {int(context * ratio)}
    # Through AUTO_MASK: before the cut at p, each modality keeps int(K · r) of K.
    full = np.ones((3, 10), dtype=bool)
    assert autoregressive_view(full, "actions", 10).size == 30
    for _ in range(100):
        keep = np.stack([random_keep(rng, 10, ratio) for _ in range(3)])
        assert autoregressive_view(keep, "actions", 10).size == 3 * int(10 * ratio)


@pytest.mark.parametrize("position", range(K))
def test_auto_mask_at_full_keep_is_the_inference_view(position: int) -> None:
    """With ratio 1.0 and the "actions" mode, the training view at p is what the policy
    sees when it acts at window position p."""
    full = np.ones((3, K), dtype=bool)
    np.testing.assert_array_equal(
        autoregressive_view(full, "actions", position), inference_view(K, position)
    )
    # the other modes also hide the return ("returns") or the state too ("states") at p
    returns_mode = set(autoregressive_view(full, "returns", position).tolist())
    assert returns_mode == set(inference_view(K, position).tolist()) - {
        token_index(position, RETURN)
    }
    states_mode = set(autoregressive_view(full, "states", position).tolist())
    assert states_mode == returns_mode - {token_index(position, STATE)}


def test_released_default_trains_the_inference_view_at_every_position() -> None:
    """Mode weights (0, 0, 1) and keep ratio 1.0: every batch is the inference view at a
    uniformly drawn position (the old scheme trained it in about one batch in eight)."""
    rng = np.random.default_rng(2)
    views = [tuple(sample_training_mask(rng, K, (1.0,), (0.0, 0.0, 1.0))) for _ in range(600)]
    expected = {tuple(inference_view(K, p)) for p in range(K)}
    assert set(views) == expected
    counts = np.array([views.count(v) for v in expected])
    assert counts.min() > 600 / K * 0.7


def test_bad_mask_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="mask mode must be one of"):
        autoregressive_view(np.ones((3, K), dtype=bool), "rewards", 1)
    with pytest.raises(ValueError, match="no visible token"):
        sample_training_mask(np.random.default_rng(0), 4, (0.2,), (1.0, 0.0, 0.0), max_tries=50)


@pytest.mark.parametrize("attention", ["bidirectional", "causal"])
def test_causal_attention_hides_later_tokens_from_the_reconstruction(attention: str) -> None:
    """``model.attention = "causal"`` (the issue-21 diagnostic): the action read at step 2
    does not move when later returns and states change; the paper's bidirectional
    model's does. ``predict_at`` reads what ``forward`` computes, in both."""
    torch.manual_seed(0)
    config = ModelConfig(width=32, heads=2, dropout=0.0, value_width=32, attention=attention)  # type: ignore[arg-type]
    model = Doctor(OBS, ACT, K, config, "causal").eval().transformer
    returns, states, actions, timesteps = _inputs()
    visible = torch.from_numpy(inference_view(K, 4))  # steps 3 and 4 visible after step 2
    changed_r, changed_s = returns.clone(), states.clone()
    changed_r[:, 3:] += 1.0
    changed_s[:, 3:] = -changed_s[:, 3:]
    with torch.no_grad():
        base = model(returns, states, actions, timesteps, visible)["actions"][:, 2]
        moved = model(changed_r, changed_s, actions, timesteps, visible)["actions"][:, 2]
        full = model(returns, states, actions, timesteps, visible)["actions"][:, 4]
        read = model.predict_at(returns, states, actions, timesteps, visible, 4)["actions"]
    torch.testing.assert_close(read, full)
    assert torch.allclose(base, moved) == (attention == "causal")


def test_bad_attention_is_refused() -> None:
    with pytest.raises(ValueError, match=r"model\.attention must be 'bidirectional' or 'causal'"):
        ModelConfig(attention="sideways")  # type: ignore[arg-type]


def test_the_average_token_is_what_the_model_embeds_and_reconstructs() -> None:
    """``model.return_token = "average"``: the masked model (and DT) given return-to-go
    R at timestep t computes what the return-to-go model computes given
    ``R · H / (H − t)``, and MTM's loss reconstructs that token, not R."""
    from doctor_rl.config import TrainConfig
    from doctor_rl.data.normalization import token_factor
    from doctor_rl.doctor.network import joint_loss
    from doctor_rl.dt.model import DecisionTransformer

    torch.manual_seed(0)
    plain = ModelConfig(width=32, heads=2, dropout=0.0, value_width=32, max_timestep=20)
    average = ModelConfig(**{**plain.__dict__, "return_token": "average"})
    returns, states, actions, timesteps = _inputs()
    fed = returns * token_factor(timesteps, 20)
    visible = torch.from_numpy(inference_view(K, 3))
    a = Doctor(OBS, ACT, K, average, "causal").eval()
    b = Doctor(OBS, ACT, K, plain, "causal").eval()
    b.load_state_dict(a.state_dict())
    with torch.no_grad():
        out_a = a.transformer(returns, states, actions, timesteps, visible)
        out_b = b.transformer(fed, states, actions, timesteps, visible)
        torch.testing.assert_close(out_a["actions"], out_b["actions"])
        assert not torch.allclose(
            out_a["actions"], b.transformer(returns, states, actions, timesteps, visible)["actions"]
        )
        dt_a, dt_b = (
            DecisionTransformer(OBS, ACT, K, average),
            DecisionTransformer(OBS, ACT, K, plain),
        )
        dt_b.load_state_dict(dt_a.state_dict())
        torch.testing.assert_close(
            dt_a.eval()(returns, states, actions, timesteps),
            dt_b.eval()(fed, states, actions, timesteps),
        )
    batch = {"returns_to_go": returns, "states": states, "actions": actions}
    batch |= {"timesteps": timesteps, "mask": torch.ones(returns.shape)}
    config = TrainConfig(task="hopper-medium", method="mtm")
    with torch.no_grad():
        loss = joint_loss(a, a, batch, visible, config, 0.7, td=False)["recon_return"]
        mse = (out_a["returns"] - fed).square().mean()
    torch.testing.assert_close(loss, mse)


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


@pytest.mark.parametrize("decoder_layers", [1, 2])
def test_value_pass_equals_the_full_decoder_at_the_state_tokens(decoder_layers: int) -> None:
    """The value pass's last layer computes the state tokens alone, and the last action
    token is left out; the result is PyTorch's own encoder and decoder, run over every
    state and action token with a causal mask, read at the state tokens (what it
    computed before 0.2)."""
    torch.manual_seed(0)
    config = ModelConfig(width=32, decoder_layers=decoder_layers, heads=2, value_width=32)
    model = Doctor(OBS, ACT, K, config, "causal").eval().transformer
    _, states, actions, timesteps = _inputs()
    tokens = model.embed(torch.zeros(states.shape[:2]), states, actions, timesteps)
    order = model._value_tokens
    mask = torch.triu(torch.ones(2 * K, 2 * K, dtype=torch.bool), diagonal=1)
    encoded = model.encoder_norm(model.encoder(tokens[:, order], mask=mask, is_causal=True))
    decoded = model.decoder(encoded + model.decoder_embedding[order], mask=mask, is_causal=True)
    full = model.decoder_norm(decoded)[:, 0::2]
    torch.testing.assert_close(model.value_latents(states, actions, timesteps), full)
    # Gradients still reach every parameter of the value pass.
    model.train()
    model.value_latents(states, actions, timesteps).square().sum().backward()
    assert model.decoder.layers[-1].linear2.weight.grad is not None
    assert model.embed_state.weight.grad is not None


@pytest.mark.parametrize("design", ["causal", "paper"])
def test_ema_moves_what_the_target_reads_and_its_bootstrap_is_unchanged(design: str) -> None:
    """The EMA skips the reconstruction heads (and, for a value-pass design, the mask
    token), which the target never reads: its bootstrap values equal those of a target
    whose every parameter was averaged."""
    import copy

    from doctor_rl.doctor.network import ema_update, target_parameter_names

    online = _doctor(design)
    target = copy.deepcopy(online)
    with torch.no_grad():
        for p in online.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    every = copy.deepcopy(target)
    ema_update(target, online, 0.3)
    with torch.no_grad():
        for t, o in zip(every.parameters(), online.parameters(), strict=True):
            t.lerp_(o, 0.3)
    names = set(target_parameter_names(online))
    assert not any(n.startswith("transformer.action_head") for n in names)
    assert ("transformer.mask_token" in names) == (design == "paper")
    for (name, t), e in zip(target.named_parameters(), every.parameters(), strict=True):
        if name in names:
            torch.testing.assert_close(t, e, rtol=0, atol=0)
    returns, states, actions, timesteps = _inputs()
    if design == "paper":
        visible = torch.from_numpy(inference_view(K, K - 1))
        args = (returns, states, actions, timesteps, visible)
        recon, recon_every = target.transformer(*args), every.transformer(*args)
        first = target.value_inputs(recon, states, actions, timesteps)
        second = every.value_inputs(recon_every, states, actions, timesteps)
    else:
        first = target.value_inputs(None, states, actions, timesteps)
        second = every.value_inputs(None, states, actions, timesteps)
    torch.testing.assert_close(first, second, rtol=0, atol=0)
    torch.testing.assert_close(
        target.value_head.q(first[:, 1], actions[:, 1]),
        every.value_head.q(second[:, 1], actions[:, 1]),
        rtol=0,
        atol=0,
    )


@pytest.mark.parametrize("causal", [False, True])
@pytest.mark.parametrize("rows", [None, slice(0, None, 2), slice(3, 5)])
def test_block_forward_is_pytorchs_layer(causal: bool, rows: slice | None) -> None:
    """``block_forward`` computes what ``nn.TransformerEncoderLayer`` does (with the
    same parameters), at every token or at ``rows`` only; in training mode its dropout
    is active and the gradients match."""
    from doctor_rl.doctor.model import block_forward, transformer_blocks

    torch.manual_seed(0)
    layer = transformer_blocks(ModelConfig(width=32, heads=4, dropout=0.0), 1).layers[0]
    x = torch.randn(3, 9, 32, requires_grad=True)
    mask = torch.triu(torch.ones(9, 9, dtype=torch.bool), diagonal=1) if causal else None
    picked = slice(None) if rows is None else rows
    expected = layer(x, src_mask=mask, is_causal=causal)[:, picked]
    got = block_forward(layer, x, causal=causal, rows=rows)
    torch.testing.assert_close(got, expected)
    (grad_expected,) = torch.autograd.grad(expected.square().sum(), x)
    (grad_got,) = torch.autograd.grad(got.square().sum(), x)
    torch.testing.assert_close(grad_got, grad_expected)
    if causal:  # row i never sees a later token
        later = x.detach().clone()
        later[:, -1] += 1.0
        changed = block_forward(layer, later, causal=True, rows=rows)
        torch.testing.assert_close(changed[:, :-1], got.detach()[:, :-1])
    dropping = transformer_blocks(ModelConfig(width=32, heads=4, dropout=0.5), 1).layers[0].train()
    first = block_forward(dropping, x.detach(), causal=causal, rows=rows)
    assert not torch.equal(first, block_forward(dropping, x.detach(), causal=causal, rows=rows))
    dropping.eval()
    assert torch.equal(
        block_forward(dropping, x.detach(), causal=causal, rows=rows),
        block_forward(dropping, x.detach(), causal=causal, rows=rows),
    )


def test_cpu_dropout_drops_the_rate_and_keeps_the_mean() -> None:
    """The CPU dropout (16-bit integer masks): a share ``rate`` of the values dropped, the
    rest scaled so the mean is kept, the gradient is the same mask and scale, the draws
    follow torch's seed, and outside training it is the identity."""
    from doctor_rl.doctor.model import dropout

    x = torch.ones(1000, 1000, requires_grad=True)
    torch.manual_seed(3)
    out = dropout(x, 0.1, training=True)
    kept = out.detach() != 0
    assert abs(kept.float().mean().item() - 0.9) < 2e-3
    assert abs(out.detach().mean().item() - 1.0) < 3e-3
    scale = 65536 / (65536 - round(0.1 * 65536))
    torch.testing.assert_close(out.detach()[kept], torch.full((int(kept.sum()),), scale))
    out.sum().backward()
    assert x.grad is not None
    torch.testing.assert_close(x.grad, out.detach())  # d(x·m·s)/dx = m·s, and x = 1
    torch.manual_seed(3)
    assert torch.equal(dropout(x.detach(), 0.1, training=True), out.detach())
    assert not torch.equal(dropout(x.detach(), 0.1, training=True), out.detach())
    assert dropout(x, 0.1, training=False) is x and dropout(x, 0.0, training=True) is x
    odd = dropout(torch.ones(3, 5, 7), 0.5, training=True)  # a size not a multiple of 4
    assert odd.shape == (3, 5, 7) and 0 < int((odd == 0).sum()) < 105
