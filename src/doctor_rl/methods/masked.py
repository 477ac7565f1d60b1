"""Doctor (the masked model and its TD value head, paper Eq. 6) and MTM (the same model
and reconstruction loss, no TD term, acting with its single return token)."""

from __future__ import annotations

import copy
from dataclasses import replace
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor, nn

from doctor_rl.config import TrainConfig
from doctor_rl.data.normalization import Normalization
from doctor_rl.doctor import Doctor, ema_update, joint_loss
from doctor_rl.double_check import BatchedDoctorPolicy, DoubleCheckConfig
from doctor_rl.methods.base import Method, Optimizers, adamw, fused


class DoctorMethod(Method):
    name: ClassVar[str] = "doctor"
    value_head: ClassVar[bool] = True
    double_check: ClassVar[bool] = True

    def build(
        self, config: TrainConfig, obs_dim: int, act_dim: int, context: int
    ) -> tuple[nn.Module, nn.Module | None, Optimizers]:
        doctor = Doctor(obs_dim, act_dim, context, config.model, config.value_design)
        # The EMA target only ever runs under no_grad for the bootstrap: eval mode, so
        # that pass draws no dropout (noisy TD targets, and a third of the step's cost at
        # width 512).
        target = copy.deepcopy(doctor).requires_grad_(False).eval()
        optimizers: Optimizers = {
            "transformer": adamw(doctor.transformer.parameters(), config),
            "value_head": torch.optim.Adam(
                doctor.value_head.parameters(),
                lr=config.value_lr,
                weight_decay=config.value_weight_decay,
                fused=fused(config),
            ),
        }
        return doctor, target, optimizers

    def loss(
        self,
        model: nn.Module,
        target: nn.Module | None,
        batch: dict[str, Tensor],
        visible: Tensor,
        config: TrainConfig,
        expectile: float,
    ) -> dict[str, Tensor]:
        assert isinstance(model, Doctor) and isinstance(target, Doctor)
        # The TD term of Eq. 6 trains the value head; without one (MTM) only the
        # reconstruction is left.
        return joint_loss(model, target, batch, visible, config, expectile, td=self.value_head)

    def after_step(self, model: nn.Module, target: nn.Module | None, config: TrainConfig) -> None:
        """The EMA update of the target the value head bootstraps from (MTM: none, its
        target is never read)."""
        if self.value_head:
            assert isinstance(model, Doctor) and isinstance(target, Doctor)
            ema_update(target, model, config.target_ema)

    def policy(
        self,
        model: nn.Module,
        normalization: Normalization,
        config: TrainConfig,
        target_returns: np.ndarray,
        double_check: Any,
        seed: int,
    ) -> BatchedDoctorPolicy:
        assert isinstance(model, Doctor)
        check = double_check or DoubleCheckConfig()
        if not self.value_head:  # nothing to choose by: the return token asked for
            check = replace(check, num_candidates=1, values=False)
        return BatchedDoctorPolicy(
            model, normalization, config.discount, target_returns, check, seed
        )


class MTMMethod(DoctorMethod):
    """MTM (Wu et al. 2023): Doctor's network and reconstruction loss without the TD term;
    it acts on the return token it is given (the double check with N = 1, no values). It
    keeps Doctor's value head, EMA target and their optimizer state in its checkpoints
    (unused), so its runs load as they always have."""

    name: ClassVar[str] = "mtm"
    value_head: ClassVar[bool] = False
