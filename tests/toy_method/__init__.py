"""A toy return-conditioned method, in a package of its own (issue 41's bar): an MLP
from (normalised state, return token) to the action, trained by MSE on the data's
actions, acting on the current state and target. Registering it is one line:
``register_method(ToyMethod())``; nothing in doctor_rl changes for it."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor, nn

from doctor_rl.config import TrainConfig
from doctor_rl.data.normalization import Normalization
from doctor_rl.history import ReturnConditionedHistory
from doctor_rl.methods.base import Method, Optimizers, StepInputs, adamw


class ToyNet(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, context: int):
        super().__init__()
        self.obs_dim, self.act_dim, self.context = obs_dim, act_dim, context
        self.net = nn.Sequential(nn.Linear(obs_dim + 1, 32), nn.ReLU(), nn.Linear(32, act_dim))

    def forward(self, states: Tensor, returns: Tensor) -> Tensor:
        return self.net(torch.cat([states, returns.unsqueeze(-1)], dim=-1))  # type: ignore[no-any-return]


class ToyPolicy(ReturnConditionedHistory):
    def __init__(self, model: ToyNet, normalization: Normalization, discount: float, targets: Any):
        self.model = model.eval()
        super().__init__(
            model.obs_dim, model.act_dim, model.context, normalization, discount, targets
        )

    @torch.no_grad()
    def act(self, observations: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        self._record_state(observations)
        returns, states, _, _, p = self.window()
        actions: np.ndarray = self.model(states[:, p], returns[:, p]).numpy()
        self._record_action(actions)
        return actions


class ToyMethod(Method):
    name: ClassVar[str] = "toy"
    metrics: ClassVar[tuple[str, ...]] = ("action_mse",)
    scheduled: ClassVar[str] = "net"

    def build(
        self, config: TrainConfig, obs_dim: int, act_dim: int, context: int
    ) -> tuple[nn.Module, nn.Module | None, Optimizers]:
        model = ToyNet(obs_dim, act_dim, context)
        return model, None, {"net": adamw(model.parameters(), config)}

    def loss(
        self,
        model: nn.Module,
        target: nn.Module | None,
        batch: dict[str, Tensor],
        config: TrainConfig,
        step: StepInputs,
    ) -> dict[str, Tensor]:
        predicted = model(batch["states"], batch["returns_to_go"])
        valid = batch["mask"].float()
        error = (predicted - batch["actions"]).square().mean(-1)
        loss = (error * valid).sum() / valid.sum().clamp(min=1)
        return {"loss": loss, "action_mse": loss.detach()}

    def policy(
        self,
        model: nn.Module,
        normalization: Normalization,
        config: TrainConfig,
        target_returns: np.ndarray,
        double_check: Any,
        seed: int,
    ) -> ToyPolicy:
        assert isinstance(model, ToyNet)
        return ToyPolicy(model, normalization, config.discount, target_returns)
