"""Decision Transformer (Chen et al., 2021) in doctor-rl's framework.

A causal GPT over ``(R_0, s_0, a_0, R_1, …)`` tokens; the action ``a_t`` is predicted
from the output at the state token ``s_t`` (which has seen ``R_≤t, s_≤t, a_<t``),
trained by MSE on the valid steps; evaluation conditions on the target return and
updates it by ``R ← R − r`` (its runs use ``discount = 1``, undiscounted returns-to-go).
Same window sampler, normalisation, trainer, checkpoints and evaluator as Doctor.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from doctor_rl.config import ModelConfig
from doctor_rl.data.normalization import Normalization
from doctor_rl.doctor.model import (
    NUM_MODALITIES,
    STATE,
    fed_return_tokens,
    run_blocks,
    transformer_blocks,
)
from doctor_rl.history import ReturnConditionedHistory


class DecisionTransformer(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, context: int, config: ModelConfig):
        super().__init__()
        width = config.width
        self.obs_dim, self.act_dim, self.context, self.config = obs_dim, act_dim, context, config
        self.embed_return = nn.Linear(1, width)
        self.embed_state = nn.Linear(obs_dim, width)
        self.embed_action = nn.Linear(act_dim, width)
        self.timestep_embedding = nn.Embedding(config.max_timestep + 1, width)
        nn.init.normal_(self.timestep_embedding.weight, std=0.02)
        self.embed_norm = nn.LayerNorm(width)
        # As many blocks as Doctor's encoder and decoder together: the same capacity.
        self.blocks = transformer_blocks(config, config.encoder_layers + config.decoder_layers)
        self.final_norm = nn.LayerNorm(width)
        self.action_head = nn.Linear(width, act_dim)

    def forward(
        self, returns: Tensor, states: Tensor, actions: Tensor, timesteps: Tensor
    ) -> Tensor:
        """Predicted actions (B, K, act_dim), each from its state token."""
        embedded = self.embed_return(fed_return_tokens(returns, timesteps, self.config)[..., None])
        return torch.tanh(
            self.action_head(self.state_outputs(embedded, states, actions, timesteps))
        )

    def state_outputs(
        self, return_tokens: Tensor, states: Tensor, actions: Tensor, timesteps: Tensor
    ) -> Tensor:
        """(B, K, width): the causal blocks' outputs at the state tokens, for the return
        tokens' embeddings ``return_tokens`` (B, K, width) and the steps' states and
        actions (each with its timestep embedding added)."""
        batch, steps = states.shape[:2]
        time = self.timestep_embedding(timesteps.clamp(0, self.config.max_timestep))
        tokens = torch.stack(
            [
                return_tokens + time,
                self.embed_state(states) + time,
                self.embed_action(actions) + time,
            ],
            dim=2,
        ).reshape(batch, NUM_MODALITIES * steps, -1)
        hidden = self.final_norm(run_blocks(self.blocks, self.embed_norm(tokens), causal=True))
        outputs: Tensor = hidden.reshape(batch, steps, NUM_MODALITIES, -1)[:, :, STATE]
        return outputs


def dt_loss(model: DecisionTransformer, batch: dict[str, Tensor]) -> dict[str, Tensor]:
    predicted = model(batch["returns_to_go"], batch["states"], batch["actions"], batch["timesteps"])
    valid = batch["mask"].float()
    error = (predicted.float() - batch["actions"]).square().mean(-1)
    loss = (error * valid).sum() / valid.sum().clamp(min=1)
    zero = torch.zeros((), device=loss.device)
    return {
        "loss": loss,
        "recon_action": loss.detach(),
        "recon_return": zero,
        "recon_state": zero,
        "td": zero,
        "q_mean": zero,
    }


class BatchedDTPolicy(ReturnConditionedHistory):
    """DT's evaluation: condition on the target, act, ``R ← (R − r)/γ`` (γ = 1: ``R − r``)."""

    def __init__(
        self,
        model: DecisionTransformer,
        normalization: Normalization,
        discount: float,
        target_returns: np.ndarray,
    ):
        self.model = model.eval()
        super().__init__(
            model.obs_dim, model.act_dim, model.context, normalization, discount, target_returns
        )

    @torch.no_grad()
    def act(self, observations: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        """``active`` is accepted and not used: DT's one causal pass per step is cheap, and
        computing every row keeps its batch (and so its last digits) the same."""
        self._record_state(observations)
        returns, states, actions, timesteps, p = self.window(next(self.model.parameters()).device)
        predicted: np.ndarray = self.model(returns, states, actions, timesteps)[:, p].cpu().numpy()
        self._record_action(predicted)
        return predicted
