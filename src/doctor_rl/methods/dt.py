"""Decision Transformer (Chen et al. 2021) as a method: :mod:`doctor_rl.baselines.dt`."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from torch import Tensor, nn

from doctor_rl.baselines.dt import BatchedDTPolicy, DecisionTransformer, dt_loss
from doctor_rl.config import TrainConfig
from doctor_rl.data.normalization import Normalization
from doctor_rl.methods.base import Method, Optimizers, adamw


class DTMethod(Method):
    name: ClassVar[str] = "dt"

    def build(
        self, config: TrainConfig, obs_dim: int, act_dim: int, context: int
    ) -> tuple[nn.Module, nn.Module | None, Optimizers]:
        model = DecisionTransformer(obs_dim, act_dim, context, config.model)
        return model, None, {"transformer": adamw(model.parameters(), config)}

    def loss(
        self,
        model: nn.Module,
        target: nn.Module | None,
        batch: dict[str, Tensor],
        visible: Tensor,
        config: TrainConfig,
        expectile: float,
    ) -> dict[str, Tensor]:
        assert isinstance(model, DecisionTransformer)
        return dt_loss(model, batch)

    def policy(
        self,
        model: nn.Module,
        normalization: Normalization,
        config: TrainConfig,
        target_returns: np.ndarray,
        double_check: Any,
        seed: int,
    ) -> BatchedDTPolicy:
        assert isinstance(model, DecisionTransformer)
        return BatchedDTPolicy(model, normalization, config.discount, target_returns)
