"""Doctor (the masked model and its TD value head, paper Eq. 6) and MTM (the same model
and reconstruction loss, no TD term, acting with its single return token)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor, nn

from doctor_rl.config import TrainConfig
from doctor_rl.data.normalization import Normalization
from doctor_rl.doctor.double_check import BatchedDoctorPolicy, DoubleCheckConfig
from doctor_rl.doctor.network import Doctor, ema_update, joint_loss, value_calibration
from doctor_rl.methods.base import Method, Optimizers, StepInputs, with_value_head


class DoctorMethod(Method):
    name: ClassVar[str] = "doctor"
    value_head: ClassVar[bool] = True
    double_check: ClassVar[bool] = True
    masked: ClassVar[bool] = True
    metrics: ClassVar[tuple[str, ...]] = (
        "recon_return",
        "recon_state",
        "recon_action",
        "td",
        "q_mean",
        "td_share_loss",
        "td_share_grad",
    )

    def build(
        self, config: TrainConfig, obs_dim: int, act_dim: int, context: int
    ) -> tuple[nn.Module, nn.Module | None, Optimizers]:
        doctor = Doctor(obs_dim, act_dim, context, config.model, config.experimental.value_design)
        target, optimizers = with_value_head(doctor, config)
        return doctor, target, optimizers

    def loss(
        self,
        model: nn.Module,
        target: nn.Module | None,
        batch: dict[str, Tensor],
        config: TrainConfig,
        step: StepInputs,
    ) -> dict[str, Tensor]:
        assert isinstance(model, Doctor) and isinstance(target, Doctor)
        assert step.visible is not None  # a masked method: the trainer draws its masks
        visible, normalization = step.visible, step.normalization
        expectile = config.resolved_expectile()
        # The TD term of Eq. 6 trains the value head; without one (MTM) only the
        # reconstruction is left.
        if not self.value_head:
            return joint_loss(model, target, batch, visible, config, expectile, td=False)
        unit = normalization.td_loss_unit(config.td_normalization)
        # the ordering term's margin in standard deviations of the scaled return-to-go
        q_unit = (
            normalization.td_loss_unit("return_std") ** 0.5
            if config.experimental.order_weight
            else 1.0
        )
        return joint_loss(
            model, target, batch, visible, config, expectile, td_unit=unit, q_unit=q_unit
        )

    def backward(self, losses: dict[str, Tensor], model: nn.Module) -> dict[str, float]:
        """The TD term's gradient and the reconstruction's, taken apart (the value pass and
        the reconstruction pass are separate graphs, so this costs what one backward of
        their sum does), then summed into ``.grad``. Logged: the TD term's share of the
        gradient norm that reaches the shared transformer, ``|g_TD| / (|g_TD| + |g_rec|)``
        (METHOD.md §4 item 4)."""
        if not self.value_head:
            return super().backward(losses, model)
        assert isinstance(model, Doctor)
        shared = [p for p in model.transformer.parameters() if p.requires_grad]
        td_term = losses["td_term"]
        td_grads: tuple[Tensor | None, ...] = (None,) * len(shared)
        if td_term.requires_grad:
            # "paper" reads q from the reconstruction pass: the graphs are shared there
            keep = model.value_head.reads_reconstruction
            heads = [p for p in model.value_head.parameters() if p.requires_grad]
            grads = torch.autograd.grad(
                td_term, shared + heads, retain_graph=keep, allow_unused=True
            )
            td_grads = grads[: len(shared)]
            for head, grad in zip(heads, grads[len(shared) :], strict=True):
                head.grad = grad
        order_grads: tuple[Tensor | None, ...] = (None,) * len(shared)
        if "order_term" in losses:  # the transformer's only: q is held fixed there
            order_grads = torch.autograd.grad(
                losses["order_term"], shared, retain_graph=True, allow_unused=True
            )
        losses["recon"].backward()  # type: ignore[no-untyped-call]
        td_norm = _norm([g for g in td_grads if g is not None])
        recon_norm = _norm([p.grad for p in shared if p.grad is not None])
        for p, g in zip(shared, td_grads, strict=True):
            if g is not None:
                p.grad = g if p.grad is None else p.grad.add_(g)
        for p, g in zip(shared, order_grads, strict=True):
            if g is not None:
                p.grad = g if p.grad is None else p.grad.add_(g)
        return {"td_share_grad": td_norm / max(td_norm + recon_norm, 1e-30)}

    def diagnostics(
        self,
        model: nn.Module,
        held_out: Callable[[], dict[str, Tensor]],
        normalization: Normalization,
    ) -> dict[str, float]:
        """The value check (:func:`doctor_rl.doctor.network.value_calibration`); MTM's
        value head is never trained, so it has none (and draws no windows)."""
        if not self.value_head:
            return {}
        assert isinstance(model, Doctor)
        return value_calibration(model, held_out(), normalization)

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


def _norm(tensors: list[Tensor]) -> float:
    """The global L2 norm of a list of gradients (0 for none)."""
    if not tensors:
        return 0.0
    return float(torch.linalg.vector_norm(torch.stack(torch._foreach_norm(tensors))))


class MTMMethod(DoctorMethod):
    """MTM (Wu et al. 2023): Doctor's network and reconstruction loss without the TD term;
    it acts on the return token it is given (the double check with N = 1, no values). It
    keeps Doctor's value head, EMA target and their optimizer state in its checkpoints
    (unused), so its runs load as they always have."""

    name: ClassVar[str] = "mtm"
    value_head: ClassVar[bool] = False
    metrics: ClassVar[tuple[str, ...]] = ("recon_return", "recon_state", "recon_action")
