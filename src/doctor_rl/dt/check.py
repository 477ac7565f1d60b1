"""Decision Transformer with Doctor's double check (issue 38 item 6(a), beyond the paper).

The double check is method-agnostic: it needs a model that proposes an action for each
candidate return and a value head that says which one will get there. Here the proposer
is :class:`~doctor_rl.dt.model.DecisionTransformer`, whose action follows its return
token beyond the data's support (E2), and the value is Doctor's ``causal`` design on
DT's own blocks: a second, return-blind pass (every return token replaced by one learned
embedding; the attention is causal anyway) whose state-token latents feed ``Q(z_t, a_t)``,
trained jointly with DT's action loss by Eq. 5 with Doctor's target
(:func:`doctor_rl.doctor.network.window_td`: n-step, EMA target, the TD unit and weight).
:class:`CheckedDT` is a :class:`~doctor_rl.doctor.network.Doctor`, so the double-check policy,
the value check and the checkpoints serve it unchanged.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from doctor_rl.config import ModelConfig, TrainConfig
from doctor_rl.doctor.network import Doctor, shifted_window, window_td
from doctor_rl.doctor.value import ValueHead
from doctor_rl.dt.model import DecisionTransformer, dt_loss


class ValuePassDT(DecisionTransformer):
    """DT plus its return-blind value pass, with the masked model's interface the double
    check reads (:meth:`predict_at`, :meth:`value_latents`)."""

    def __init__(self, obs_dim: int, act_dim: int, context: int, config: ModelConfig):
        super().__init__(obs_dim, act_dim, context, config)
        self.blind_return = nn.Parameter(torch.zeros(config.width))

    def value_latents(self, states: Tensor, actions: Tensor, timesteps: Tensor) -> Tensor:
        """(B, K, width): the state tokens' outputs with every return token replaced by
        ``blind_return``; causal, so position t sees ``s_≤t, a_<t`` and no return."""
        blind = self.blind_return.expand(*states.shape[:2], -1)
        return self.state_outputs(blind, states, actions, timesteps)

    def predict_at(
        self,
        returns: Tensor,
        states: Tensor,
        actions: Tensor,
        timesteps: Tensor,
        visible: Tensor,
        position: int,
    ) -> dict[str, Tensor | None]:
        """The action at window ``position`` for each row (``visible`` is the masked
        model's and not used: DT sees everything before the action, causally)."""
        predicted = self(returns, states, actions, timesteps)[:, position]
        return {"actions": predicted, "state_latents": None}


class CheckedDT(Doctor):
    """:class:`ValuePassDT` and Doctor's ``causal`` value head."""

    transformer: ValuePassDT  # type: ignore[assignment]

    def __init__(self, obs_dim: int, act_dim: int, context: int, model: ModelConfig):
        nn.Module.__init__(self)
        self.transformer = ValuePassDT(obs_dim, act_dim, context, model)
        self.value_head = ValueHead(model.width, act_dim, model.value_width)


def dt_check_loss(
    model: CheckedDT,
    target: CheckedDT,
    batch: dict[str, Tensor],
    config: TrainConfig,
    expectile: float,
    td_unit: float,
) -> dict[str, Tensor]:
    """DT's action MSE (:func:`~doctor_rl.dt.model.dt_loss`) plus ``td_weight`` ×
    Eq. 5 / ``td_unit`` on the value pass."""
    states, actions, timesteps = batch["states"], batch["actions"], batch["timesteps"]
    losses = dt_loss(model.transformer, batch)
    latents = model.transformer.value_latents(states, actions, timesteps)
    with torch.no_grad():
        next_latents = target.transformer.value_latents(*shifted_window(batch)[1:])
    temporal = window_td(model, target, batch, latents, next_latents, config, expectile)
    losses["td"] = temporal["td"] / td_unit
    losses["q_mean"] = temporal["q_mean"].detach()
    losses["loss"] = losses["loss"] + config.td_weight * losses["td"]
    return losses
