"""The masked trajectory model (paper 3.1, D.1–D.2; METHOD.md §3).

A window of K steps is the token sequence ``(R_0, s_0, a_0, …, R_{K−1}, s_{K−1}, a_{K−1})``;
token ``3·t + m`` is modality ``m`` (0 return, 1 state, 2 action) of step ``t``.
Each modality has its own linear embedding, plus a learned modality embedding, a
learned position embedding and (optionally) the absolute timestep, as DT does.

MAE-style encoder–decoder: masked tokens are dropped before the bidirectional
encoder; the decoder gets the encoded visible tokens and a learned mask token at
every masked place, in the original order; per-modality heads (2-layer MLP with
LayerNorm) reconstruct R, s and a.

The same transformer also runs a *value pass* (:meth:`value_latents`): return
tokens removed, causal attention, so the latent of step t has seen only
``s_≤t, a_<t`` — the view the value head gets at inference (METHOD.md §4).

This module imports neither Gymnasium nor the data layer.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from doctor_rl.config import ModelConfig
from doctor_rl.data.return_token import fed_tokens

RETURN, STATE, ACTION = 0, 1, 2
NUM_MODALITIES = 3


def token_index(step: int | Tensor, modality: int) -> int | Tensor:
    return NUM_MODALITIES * step + modality


def transformer_blocks(config: ModelConfig, layers: int) -> nn.TransformerEncoder:
    """Pre-norm transformer blocks (GELU, 4× MLP) at the config's width, heads and dropout.

    PyTorch's modules hold the parameters (their names, shapes and initialisation are
    the checkpoints'); :func:`run_blocks` runs them."""
    layer = nn.TransformerEncoderLayer(
        d_model=config.width,
        nhead=config.heads,
        dim_feedforward=4 * config.width,
        dropout=config.dropout,
        activation="gelu",
        batch_first=True,
        norm_first=True,
    )
    return nn.TransformerEncoder(layer, num_layers=layers, enable_nested_tensor=False)


def fed_return_tokens(returns: Tensor, timesteps: Tensor, config: ModelConfig) -> Tensor:
    """The return tokens a model embeds (and reconstructs) from the return-to-go
    ``returns`` (B, K) at ``timesteps``: themselves, or the average token of
    ``config.return_token = "average"`` (H = ``max_timestep``;
    :mod:`doctor_rl.data.return_token`)."""
    return fed_tokens(returns, timesteps, config.token_horizon)


def run_blocks(blocks: nn.TransformerEncoder, x: Tensor, causal: bool = False) -> Tensor:
    """``blocks(x)`` (``causal``: each token attends to itself and the ones before it),
    computed by :func:`block_forward`."""
    for layer in blocks.layers:
        x = block_forward(layer, x, causal=causal)
    return x


def block_forward(
    layer: nn.Module, x: Tensor, causal: bool = False, rows: slice | None = None
) -> Tensor:
    """A pre-norm :class:`nn.TransformerEncoderLayer` (as :func:`transformer_blocks`
    builds it), the same function as its ``forward`` with fewer layout copies: one packed
    q/k/v product read in place by ``scaled_dot_product_attention`` (PyTorch's module
    moves the batch to the middle and back, copying at every step).

    ``rows``: compute the outputs at those tokens only (queries there, keys and values at
    every token), ``== block(x)[:, rows]``; with ``causal``, row i of the sequence attends
    to the tokens up to i."""
    assert isinstance(layer, nn.TransformerEncoderLayer) and layer.norm_first
    attention = layer.self_attn
    batch, length, width = x.shape
    heads = attention.num_heads
    dim = width // heads
    weight, bias = attention.in_proj_weight, attention.in_proj_bias
    normed = layer.norm1(x)
    mask: Tensor | None = None
    if rows is None:
        qkv = F.linear(normed, weight, bias).view(batch, length, 3, heads, dim)
        query, key, value = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # (B, H, L, D) each
        residual = x
    else:
        queries = torch.arange(length, device=x.device)[rows]
        q = F.linear(normed[:, rows], weight[:width], bias[:width])
        query = q.view(batch, -1, heads, dim).transpose(1, 2)
        kv = F.linear(normed, weight[width:], bias[width:]).view(batch, length, 2, heads, dim)
        key, value = kv.permute(2, 0, 3, 1, 4).unbind(0)
        residual = x[:, rows]
        if causal:  # True = may attend
            mask = queries[:, None] >= torch.arange(length, device=x.device)[None, :]
    attended = F.scaled_dot_product_attention(
        query,
        key,
        value,
        attn_mask=mask,
        dropout_p=attention.dropout if layer.training else 0.0,
        is_causal=causal and rows is None,
    )
    merged = attended.transpose(1, 2).reshape(batch, residual.shape[1], width)
    rate, training = layer.dropout.p, layer.training
    out = residual + dropout(attention.out_proj(merged), rate, training)
    hidden = dropout(F.gelu(layer.linear1(layer.norm2(out))), rate, training)
    return out + dropout(layer.linear2(hidden), rate, training)


class _KeepAndScale(torch.autograd.Function):
    """``x · keep · scale`` with ``keep`` a bool mask: the mask, not a float copy of it,
    is what the backward keeps."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, keep: Tensor, scale: float) -> Tensor:
        ctx.save_for_backward(keep)
        ctx.scale = scale
        return torch.where(keep, x, x.new_zeros(())).mul_(scale)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None, None]:
        (keep,) = ctx.saved_tensors
        return torch.where(keep, grad, grad.new_zeros(())).mul_(ctx.scale), None, None


def dropout(x: Tensor, rate: float, training: bool) -> Tensor:
    """Inverted dropout. On a GPU, PyTorch's. On the CPU, PyTorch's ``bernoulli_`` draws
    one number per element in a serial loop (a third of the ``paper`` step's time here);
    this draws the mask as 16-bit integers, four from each 64-bit draw of torch's
    generator (so checkpoints and seeds cover it): a quarter of the draws (the step
    times are in docs/results/perf/perf.md). The rate is rounded to a multiple of 2⁻¹⁶
    (0.1 → 0.100006); the kept values are scaled by 1 / (1 − the rounded rate)."""
    if not training or rate == 0.0:
        return x
    if x.device.type != "cpu":
        return F.dropout(x, rate, training=True)
    dropped = round(rate * 65536)  # of 65536 values of a uniform 16-bit integer
    count = x.numel()
    bits = torch.empty((count + 3) // 4, dtype=torch.int64).random_(-(2**63), 2**63 - 1)
    keep = bits.view(torch.int16)[:count].view(x.shape) >= dropped - 32768
    out: Tensor = _KeepAndScale.apply(x, keep, 65536 / (65536 - dropped))  # type: ignore[no-untyped-call]
    return out


class DecodingHead(nn.Module):
    """2-layer MLP with LayerNorm (paper D.1)."""

    def __init__(self, width: int, out_dim: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(width, width), nn.LayerNorm(width), nn.GELU(), nn.Linear(width, out_dim)
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)  # type: ignore[no-any-return]


class MaskedTrajectoryModel(nn.Module):
    _value_tokens: Tensor

    def __init__(self, obs_dim: int, act_dim: int, context: int, config: ModelConfig):
        super().__init__()
        width = config.width
        self.obs_dim, self.act_dim, self.context, self.config = obs_dim, act_dim, context, config
        self.embed_return = nn.Linear(1, width)
        self.embed_state = nn.Linear(obs_dim, width)
        self.embed_action = nn.Linear(act_dim, width)
        self.modality_embedding = nn.Parameter(torch.zeros(NUM_MODALITIES, width))
        self.position_embedding = nn.Parameter(torch.zeros(context, width))
        self.timestep_embedding = (
            nn.Embedding(config.max_timestep + 1, width) if config.timestep_embedding else None
        )
        self.encoder = transformer_blocks(config, config.encoder_layers)
        self.encoder_norm = nn.LayerNorm(width)
        self.mask_token = nn.Parameter(torch.zeros(width))
        self.decoder_embedding = nn.Parameter(torch.zeros(NUM_MODALITIES * context, width))
        self.decoder = transformer_blocks(config, config.decoder_layers)
        self.decoder_norm = nn.LayerNorm(width)
        self.return_head = DecodingHead(width, 1)
        self.state_head = DecodingHead(width, obs_dim)
        self.action_head = DecodingHead(width, act_dim)
        if self.timestep_embedding is not None:
            nn.init.normal_(self.timestep_embedding.weight, std=0.02)
        for parameter in (
            self.modality_embedding,
            self.position_embedding,
            self.mask_token,
            self.decoder_embedding,
        ):
            nn.init.normal_(parameter, std=0.02)
        # Token order of the value pass: s_0, a_0, s_1, a_1, …
        sa = [token_index(t, m) for t in range(context) for m in (STATE, ACTION)]
        self.register_buffer("_value_tokens", torch.tensor(sa), persistent=False)
        self._causal = config.attention == "causal"

    # ------------------------------------------------------------------ tokens
    def embed(self, returns: Tensor, states: Tensor, actions: Tensor, timesteps: Tensor) -> Tensor:
        """(B, K, ·) inputs → (B, 3K, width) tokens."""
        tokens = fed_return_tokens(returns, timesteps, self.config)
        parts = [self.embed_return(tokens.unsqueeze(-1)), self.embed_state(states)]
        parts.append(self.embed_action(actions))
        return self._embed_steps(parts, RETURN, timesteps)

    def _embed_steps(self, parts: list[Tensor], first: int, timesteps: Tensor) -> Tensor:
        """Embedded modalities ``first, first + 1, …`` ((B, K, width) each) → (B, M·K,
        width) step-major tokens, with the modality, position and timestep embeddings."""
        batch, steps = timesteps.shape
        tokens = torch.stack(parts, dim=2)  # (B, K, M, width)
        modality = self.modality_embedding[first : first + len(parts)]
        tokens = tokens + modality + self.position_embedding[:steps, None]
        if self.timestep_embedding is not None:
            clipped = timesteps.clamp(0, self.config.max_timestep)
            tokens = tokens + self.timestep_embedding(clipped)[:, :, None]
        return tokens.reshape(batch, len(parts) * steps, -1)

    # ------------------------------------------------------------------ reconstruction
    def forward(
        self,
        returns: Tensor,
        states: Tensor,
        actions: Tensor,
        timesteps: Tensor,
        visible: Tensor,
    ) -> dict[str, Tensor]:
        """Reconstruct every token from the ``visible`` ones (paper Eq. 3–4).

        ``visible``: indices of the visible tokens, shared by the whole batch (as MTM
        does), at least one. Returns predictions of ``returns (B, K)``, ``states``,
        ``actions`` and the decoder ``latents (B, K, 3, width)``.
        """
        hidden = self._decoder_input(returns, states, actions, timesteps, visible)
        batch, length, width = hidden.shape
        decoded = self.decoder_norm(run_blocks(self.decoder, hidden, self._causal))
        latents = decoded.reshape(batch, length // NUM_MODALITIES, NUM_MODALITIES, width)
        return {
            "returns": self.return_head(latents[:, :, RETURN]).squeeze(-1),
            "states": self.state_head(latents[:, :, STATE]),
            "actions": torch.tanh(self.action_head(latents[:, :, ACTION])),
            "latents": latents,
        }

    def predict_at(
        self,
        returns: Tensor,
        states: Tensor,
        actions: Tensor,
        timesteps: Tensor,
        visible: Tensor,
        position: int,
    ) -> dict[str, Tensor]:
        """What acting reads of :meth:`forward`, and only that: the action predicted at
        window position ``position`` (B, act_dim) and the decoder latent of its state
        token (B, width). The decoder's last layer and the heads run at those two tokens
        alone (the double check calls this on E·N windows per step); the values equal
        ``forward``'s at ``position``."""
        hidden = self._decoder_input(returns, states, actions, timesteps, visible)
        state, action = token_index(position, STATE), token_index(position, ACTION)
        rows = slice(int(state), int(action) + 1)  # the two tokens are adjacent
        decoded = self._decode_rows(hidden, rows, self._causal)
        return {
            "actions": torch.tanh(self.action_head(decoded[:, 1])),
            "state_latents": decoded[:, 0],
        }

    # ------------------------------------------------------------------ value pass
    def value_latents(self, states: Tensor, actions: Tensor, timesteps: Tensor) -> Tensor:
        """Latent of every state token with return tokens removed and causal attention.

        The latent of step t is a function of ``s_0..s_t`` and ``a_0..a_{t−1}`` only:
        it never sees a return token nor the future (METHOD.md §4, requirements 1–2).
        The tokens ``s_0, a_0, …, s_{K−1}``: the last action would only be seen by tokens
        after it, and no state token is, so it is left out (the latents are the same).
        """
        steps = states.shape[1]
        tokens = self._embed_steps(
            [self.embed_state(states), self.embed_action(actions)], STATE, timesteps
        )[:, : 2 * steps - 1]
        order = self._value_tokens[: 2 * steps - 1]
        encoded = self.encoder_norm(run_blocks(self.encoder, tokens, causal=True))
        # Only the state tokens' outputs are read: the last layer computes those alone
        # (queries at the state tokens, keys and values at every token before them).
        return self._decode_rows(encoded + self.decoder_embedding[order], slice(0, None, 2), True)

    # ------------------------------------------------------------------ shared pieces
    def _decoder_input(
        self, returns: Tensor, states: Tensor, actions: Tensor, timesteps: Tensor, visible: Tensor
    ) -> Tensor:
        """The reconstruction pass up to the decoder: the ``visible`` tokens encoded, a
        mask token at every other place, plus the decoder's position embedding."""
        tokens = self.embed(returns, states, actions, timesteps)
        batch, length, width = tokens.shape
        # ``visible`` is sorted, so the encoder's causal order is the tokens' own order.
        encoded = self.encoder_norm(run_blocks(self.encoder, tokens[:, visible], self._causal))
        full = self.mask_token.to(encoded.dtype).expand(batch, length, width).clone()
        full[:, visible] = encoded
        return full + self.decoder_embedding[:length]

    def _decode_rows(self, hidden: Tensor, rows: slice, causal: bool) -> Tensor:
        """The decoder (and its final norm) read at the token ``rows`` only: every layer but
        the last on all tokens, the last at ``rows`` (:func:`block_forward`). ``causal``:
        the value pass's attention, else the reconstruction pass's (bidirectional)."""
        *first, last = self.decoder.layers
        for layer in first:
            hidden = block_forward(layer, hidden, causal=causal)
        decoded: Tensor = self.decoder_norm(block_forward(last, hidden, causal=causal, rows=rows))
        return decoded


# ---------------------------------------------------------------------- masks
def inference_view(context: int, current: int) -> np.ndarray:
    """Visible tokens at inference, with the current step at position ``current``:
    returns and states up to now, past actions; current and future actions masked."""
    visible = [token_index(t, m) for t in range(current + 1) for m in (RETURN, STATE)]
    visible += [token_index(t, ACTION) for t in range(current)]
    return np.sort(np.array(visible, dtype=np.int64))


# MTM's order of the modalities for AUTO_MASK's mode (masks.py, create_random_autoregressize_mask):
# the modalities before the mode keep position p, the mode and those after it lose it.
MASK_MODES = ("states", "returns", "actions")
_MODE_MODALITY = {"states": STATE, "returns": RETURN, "actions": ACTION}


def random_keep(rng: np.random.Generator, context: int, keep_ratio: float) -> np.ndarray:
    """One modality's random part of MTM's mask: ``int(K · keep_ratio)`` of the K
    positions kept (True), the rest masked; a ratio is the share KEPT (1.0 keeps all)."""
    keep = np.zeros(context, dtype=bool)
    keep[: int(context * keep_ratio)] = True
    rng.shuffle(keep)
    return keep


def autoregressive_view(keep: np.ndarray, mode: str, position: int) -> np.ndarray:
    """MTM's AUTO_MASK: from a (3, K) keep pattern (rows RETURN, STATE, ACTION), mask
    everything after ``position``; the ``mode`` modality and the ones after it in
    :data:`MASK_MODES` lose ``position`` too. Returns the visible token indices.

    With everything kept and ``mode="actions"`` this is exactly :func:`inference_view`
    at ``position``: returns and states up to it, actions before it."""
    if mode not in MASK_MODES:
        raise ValueError(f"mask mode must be one of {', '.join(MASK_MODES)}, got {mode!r}")
    context = keep.shape[1]
    steps = np.arange(context)
    visible = np.zeros_like(keep)
    order = MASK_MODES.index(mode)
    for rank, name in enumerate(MASK_MODES):
        modality = _MODE_MODALITY[name]
        horizon = steps < position if rank >= order else steps <= position
        visible[modality] = keep[modality] & horizon
    # token index 3·t + m: transpose to step-major before flattening
    return np.flatnonzero(visible.T.reshape(-1)).astype(np.int64)


def sample_training_mask(
    rng: np.random.Generator,
    context: int,
    mask_ratios: tuple[float, ...],
    mode_weights: tuple[float, float, float],
    max_tries: int = 1000,
) -> np.ndarray:
    """Indices of the visible tokens for one batch: MTM's AUTO_MASK (paper D.1, "mask
    ratios similar to Wu et al. 2023a"; METHOD.md §3), one pattern shared by the batch.

    A mode is drawn from :data:`MASK_MODES` with ``mode_weights`` and a position p
    uniformly in the window; each modality keeps a random ``int(K · r)`` of its
    positions, r drawn from ``mask_ratios`` for that modality (the share KEPT); then
    :func:`autoregressive_view` masks the future. A pattern with nothing visible (e.g.
    p = 0 with the ``states`` mode) is drawn again, as the encoder needs one token.
    """
    weights = np.asarray(mode_weights, dtype=np.float64)
    for _ in range(max_tries):
        mode = MASK_MODES[int(rng.choice(len(MASK_MODES), p=weights / weights.sum()))]
        position = int(rng.integers(context))
        keep = np.stack(
            [random_keep(rng, context, float(rng.choice(mask_ratios))) for _ in range(3)]
        )
        visible = autoregressive_view(keep, mode, position)
        if visible.size:
            return visible
    raise ValueError(
        f"no visible token in {max_tries} masks drawn with mask_ratios {mask_ratios} and "
        f"mode_weights {mode_weights} at context {context}: raise the keep ratios"
    )
