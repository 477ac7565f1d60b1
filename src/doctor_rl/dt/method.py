"""Decision Transformer (Chen et al. 2021) as a method: :mod:`doctor_rl.dt.model`."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from torch import Tensor, nn

from doctor_rl.config import ModelConfig, RuntimeConfig, TrainConfig
from doctor_rl.data.normalization import Normalization
from doctor_rl.doctor.method import DoctorMethod
from doctor_rl.dt.check import CheckedDT, dt_check_loss
from doctor_rl.dt.model import BatchedDTPolicy, DecisionTransformer, dt_loss
from doctor_rl.methods.base import Method, Optimizers, StepInputs, adamw, with_value_head


class DTMethod(Method):
    name: ClassVar[str] = "dt"
    metrics: ClassVar[tuple[str, ...]] = ("recon_action",)

    def preset(self, name: str, task: str) -> TrainConfig:
        """At ``paper``: Decision Transformer's own defaults (Chen et al. 2021: width 128,
        1 head, dropout 0.1, batch 64, lr 1e-4, weight decay 1e-4, 10k warmup, 100k
        steps, K = 20). At ``cpu`` / ``tiny``: the same sizes and budgets as Doctor's,
        so the comparison is like for like."""
        if name != "paper":
            return super().preset(name, task)
        return TrainConfig(
            task=task,
            method=self.name,
            context=20,
            batch_size=64,
            steps=100_000,
            lr=1e-4,
            weight_decay=1e-4,
            warmup_steps=10_000,
            runtime=RuntimeConfig(bf16=False),
            model=ModelConfig(width=128, encoder_layers=2, decoder_layers=1, heads=1),
        )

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
        config: TrainConfig,
        step: StepInputs,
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


class DTCheckMethod(DTMethod):
    """DT with Doctor's double check (issue 38 item 6(a); :mod:`doctor_rl.dt.check`):
    DT's presets and action loss, plus a return-blind value pass and Doctor's value head
    trained jointly by Eq. 5, and Doctor's double-check policy at evaluation."""

    name: ClassVar[str] = "dt_check"
    value_head: ClassVar[bool] = True
    double_check: ClassVar[bool] = True
    metrics: ClassVar[tuple[str, ...]] = ("recon_action", "td", "q_mean")

    def build(
        self, config: TrainConfig, obs_dim: int, act_dim: int, context: int
    ) -> tuple[nn.Module, nn.Module | None, Optimizers]:
        model = CheckedDT(obs_dim, act_dim, context, config.model)
        target, optimizers = with_value_head(model, config)
        return model, target, optimizers

    def loss(
        self,
        model: nn.Module,
        target: nn.Module | None,
        batch: dict[str, Tensor],
        config: TrainConfig,
        step: StepInputs,
    ) -> dict[str, Tensor]:
        assert isinstance(model, CheckedDT) and isinstance(target, CheckedDT)
        unit = step.normalization.td_loss_unit(config.td_normalization)
        return dt_check_loss(model, target, batch, config, config.resolved_expectile(), unit)

    # CheckedDT is a Doctor: its EMA update, value check and double-check policy are Doctor's.
    after_step = DoctorMethod.after_step
    diagnostics = DoctorMethod.diagnostics
    policy = DoctorMethod.policy  # type: ignore[assignment]
