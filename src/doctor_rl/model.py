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

import numpy as np
import torch
from torch import Tensor, nn

from doctor_rl.config import ModelConfig

RETURN, STATE, ACTION = 0, 1, 2
NUM_MODALITIES = 3


def token_index(step: int | Tensor, modality: int) -> int | Tensor:
    return NUM_MODALITIES * step + modality


def transformer_blocks(config: ModelConfig, layers: int) -> nn.TransformerEncoder:
    """Pre-norm transformer blocks (GELU, 4× MLP) at the config's width, heads and dropout."""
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
    _causal_mask: Tensor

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
        causal = torch.triu(torch.ones(2 * context, 2 * context, dtype=torch.bool), diagonal=1)
        self.register_buffer("_causal_mask", causal, persistent=False)

    # ------------------------------------------------------------------ tokens
    def embed(self, returns: Tensor, states: Tensor, actions: Tensor, timesteps: Tensor) -> Tensor:
        """(B, K, ·) inputs → (B, 3K, width) tokens."""
        batch, steps = states.shape[:2]
        tokens = torch.stack(
            [
                self.embed_return(returns.unsqueeze(-1)),
                self.embed_state(states),
                self.embed_action(actions),
            ],
            dim=2,
        )  # (B, K, 3, width)
        tokens = tokens + self.modality_embedding + self.position_embedding[:steps, None]
        if self.timestep_embedding is not None:
            clipped = timesteps.clamp(0, self.config.max_timestep)
            tokens = tokens + self.timestep_embedding(clipped)[:, :, None]
        return tokens.reshape(batch, NUM_MODALITIES * steps, -1)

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
        tokens = self.embed(returns, states, actions, timesteps)
        batch, length, width = tokens.shape
        encoded = self.encoder_norm(self.encoder(tokens[:, visible]))
        full = self.mask_token.to(encoded.dtype).expand(batch, length, width).clone()
        full[:, visible] = encoded
        decoded = self.decoder_norm(self.decoder(full + self.decoder_embedding[:length]))
        latents = decoded.reshape(batch, length // NUM_MODALITIES, NUM_MODALITIES, width)
        return {
            "returns": self.return_head(latents[:, :, RETURN]).squeeze(-1),
            "states": self.state_head(latents[:, :, STATE]),
            "actions": torch.tanh(self.action_head(latents[:, :, ACTION])),
            "latents": latents,
        }

    # ------------------------------------------------------------------ value pass
    def value_latents(self, states: Tensor, actions: Tensor, timesteps: Tensor) -> Tensor:
        """Latent of every state token with return tokens removed and causal attention.

        The latent of step t is a function of ``s_0..s_t`` and ``a_0..a_{t−1}`` only:
        it never sees a return token nor the future (METHOD.md §4, requirements 1–2).
        """
        steps = states.shape[1]
        returns = torch.zeros(states.shape[:2], dtype=states.dtype, device=states.device)
        tokens = self.embed(returns, states, actions, timesteps)
        order = self._value_tokens[: 2 * steps]
        mask = self._causal_mask[: 2 * steps, : 2 * steps]
        encoded = self.encoder_norm(self.encoder(tokens[:, order], mask=mask, is_causal=True))
        decoded = self.decoder(encoded + self.decoder_embedding[order], mask=mask, is_causal=True)
        latents: Tensor = self.decoder_norm(decoded)[:, 0::2]  # state tokens: (B, K, width)
        return latents


# ---------------------------------------------------------------------- masks
def inference_view(context: int, current: int) -> np.ndarray:
    """Visible tokens at inference, with the current step at position ``current``:
    returns and states up to now, past actions; current and future actions masked."""
    visible = [token_index(t, m) for t in range(current + 1) for m in (RETURN, STATE)]
    visible += [token_index(t, ACTION) for t in range(current)]
    return np.sort(np.array(visible, dtype=np.int64))


def sample_training_mask(
    rng: np.random.Generator,
    context: int,
    mask_ratios: tuple[float, ...],
    inference_mask_prob: float,
) -> np.ndarray:
    """Indices of the visible tokens for one batch (paper D.1; MTM's AUTO_MASK).

    With probability ``inference_mask_prob`` the inference view at a random
    position; otherwise a random subset with a mask ratio drawn from
    ``mask_ratios`` (at least one token stays visible).
    """
    length = NUM_MODALITIES * context
    if rng.random() < inference_mask_prob:
        return inference_view(context, int(rng.integers(context)))
    ratio = float(rng.choice(mask_ratios))
    num_visible = max(1, length - round(ratio * length))
    return np.sort(rng.choice(length, size=num_visible, replace=False)).astype(np.int64)
