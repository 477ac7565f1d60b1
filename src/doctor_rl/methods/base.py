"""What a method is to the rest of doctor-rl: it builds its networks and optimizers, says
what one training step minimises and what runs after it, and makes the policy that acts
for E environments. The trainer, the agent, evaluation, fine-tuning and the experiments
ask the registry (:mod:`doctor_rl.methods`) instead of comparing method names."""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor, nn

from doctor_rl.config import TrainConfig, shared_preset
from doctor_rl.data.normalization import Normalization
from doctor_rl.doctor.value import check_value_targets
from doctor_rl.history import ReturnConditionedHistory

Optimizers = dict[str, torch.optim.Optimizer]

# The config fields only a method with a value head uses, and those only a masked model
# uses ("experimental." fields are TrainConfig.experimental's). A method that uses neither
# refuses them when they are set to anything but their default (Method.check_config).
VALUE_FIELDS = (
    "value_lr",
    "value_weight_decay",
    "expectile",
    "td_normalization",
    "td_weight",
    "target_ema",
    "experimental.value_design",
    "experimental.value_end",
    "experimental.value_mc_floor",
    "experimental.td_steps",
    "experimental.order_weight",
    "experimental.order_noise",
)
MASK_FIELDS = ("mask_ratios", "mask_mode_weights", "recon_weights", "experimental.recon_loss")


@dataclass(frozen=True)
class StepInputs:
    """What one training step gives a method's loss besides its batch: the run's
    normalisation and, for a masked method (``Method.masked``), the visible tokens of
    the step's mask (None otherwise)."""

    normalization: Normalization
    visible: Tensor | None = None


def fused(config: TrainConfig) -> bool:
    """One fused kernel per optimizer step instead of a loop over the tensors (CPU and
    CUDA: 36 → 10 ms at width 512). The update is Adam's either way; only the order of
    floating-point operations differs, and it is deterministic, so resume stays exact."""
    return torch.device(config.runtime.device).type in ("cpu", "cuda")


def adamw(parameters: Any, config: TrainConfig) -> torch.optim.AdamW:
    """The transformer's optimizer: AdamW at the config's rate, betas and weight decay."""
    return torch.optim.AdamW(
        parameters,
        lr=config.lr,
        betas=config.betas,
        weight_decay=config.weight_decay,
        fused=fused(config),
    )


def with_value_head(model: Any, config: TrainConfig) -> tuple[nn.Module, Optimizers]:
    """The EMA target and the optimizers of a model with a ``transformer`` and a
    ``value_head`` (Doctor, dt_check): AdamW for the first, Adam for the head (paper D.2).
    The target only ever runs under no_grad for the bootstrap: eval mode, so that pass
    draws no dropout (noisy TD targets, and a third of the step's cost at width 512)."""
    target = copy.deepcopy(model).requires_grad_(False).eval()
    optimizers: Optimizers = {
        "transformer": adamw(model.transformer.parameters(), config),
        "value_head": torch.optim.Adam(
            model.value_head.parameters(),
            lr=config.value_lr,
            weight_decay=config.value_weight_decay,
            fused=fused(config),
        ),
    }
    return target, optimizers


class Method(ABC):
    """One training method. Subclasses are registered by name in
    :data:`doctor_rl.methods.METHODS`."""

    name: ClassVar[str]
    # A TD value head: q of candidate actions, the double check's choice, fine-tuning.
    value_head: ClassVar[bool] = False
    # Acts through the double check (BatchedDoctorPolicy; N = 1 without a value head), so
    # its evaluations record a DoubleCheckConfig.
    double_check: ClassVar[bool] = False
    # The optimizer (by its name in :meth:`build`) whose rate follows the warmup-cosine
    # schedule; the others keep their own (Doctor's value head: value_lr).
    scheduled: ClassVar[str] = "transformer"
    # Trained on MTM's masked views: the trainer draws a mask per step for it.
    masked: ClassVar[bool] = False
    # What this method logs per step beside ``loss`` (keys of :meth:`loss` or
    # :meth:`backward`), as metrics.csv columns.
    metrics: ClassVar[tuple[str, ...]] = ()

    def preset(self, name: str, task: str) -> TrainConfig:
        """This method's config for preset ``name`` (``paper``, ``cpu``, ``tiny``) on
        ``task``: the shared sizes and budgets unless the method has its own."""
        return shared_preset(name, task, self.name)

    @abstractmethod
    def build(
        self, config: TrainConfig, obs_dim: int, act_dim: int, context: int
    ) -> tuple[nn.Module, nn.Module | None, Optimizers]:
        """The network, its EMA target (or None) and its optimizers by name (the names
        are the checkpoint's)."""

    @abstractmethod
    def loss(
        self,
        model: nn.Module,
        target: nn.Module | None,
        batch: dict[str, Tensor],
        config: TrainConfig,
        step: StepInputs,
    ) -> dict[str, Tensor]:
        """The losses of one batch; ``"loss"`` is minimised, the keys of ``metrics`` are
        logged."""

    def backward(self, losses: dict[str, Tensor], model: nn.Module) -> dict[str, float]:
        """The gradients of one step's ``losses`` into ``.grad``, and what to log of them."""
        losses["loss"].backward()  # type: ignore[no-untyped-call]
        return {}

    def check_config(self, config: TrainConfig) -> None:
        """Refuse fields of ``config`` this method does not use, set to anything but their
        default (they would be ignored in silence), naming them."""
        unused = (() if self.value_head else VALUE_FIELDS) + (() if self.masked else MASK_FIELDS)
        default = type(config)(task=config.task, method=config.method)
        set_here = [name for name in unused if _field(config, name) != _field(default, name)]
        if set_here:
            given = ", ".join(f"{name} = {_field(config, name)!r}" for name in set_here)
            lacks = [
                w
                for w, has in (("value head", self.value_head), ("masked views", self.masked))
                if not has
            ]
            raise ValueError(
                f"method {self.name!r} has no {' and no '.join(lacks)}, so it does not use "
                f"{given}; leave {'it' if len(set_here) == 1 else 'them'} at the default"
            )

    def diagnostics(
        self,
        model: nn.Module,
        held_out: Callable[[], dict[str, Tensor]],
        normalization: Normalization,
    ) -> dict[str, float]:
        """What the run's summary records about the trained model on held-out windows,
        drawn by ``held_out()`` only if this method looks at them (Doctor: its value check,
        ``value_check`` in train_summary.json); none by default."""
        return {}

    def check_data(self, config: TrainConfig, dataset: Any) -> None:
        """Refuse ``config`` on ``dataset`` if it cannot train there: a method with a
        value head whose value end leaves q without a single target."""
        if self.value_head:
            check_value_targets(config, dataset)

    def after_step(  # noqa: B027  (a hook: most methods do nothing here)
        self, model: nn.Module, target: nn.Module | None, config: TrainConfig
    ) -> None:
        """What follows each optimizer step (Doctor: the EMA update of its target)."""

    @abstractmethod
    def policy(
        self,
        model: nn.Module,
        normalization: Normalization,
        config: TrainConfig,
        target_returns: np.ndarray,
        double_check: Any,
        seed: int,
    ) -> ReturnConditionedHistory:
        """The policy for E environments asking for ``target_returns``."""


def _field(config: TrainConfig, name: str) -> Any:
    """A config field by its dotted name (``experimental.td_steps``)."""
    node: Any = config
    for part in name.split("."):
        node = getattr(node, part)
    return node
