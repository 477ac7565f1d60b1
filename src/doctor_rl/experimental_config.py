"""Research knobs, off the product path: ``TrainConfig.experimental``.

What an ablation or a lever of the investigation set, and what no product default
depends on being changed: the value designs kept for ablation, where q's target ends,
the Monte-Carlo floor, the TD target's length, the masked-only reconstruction loss and
the ordering term of issue 38 item 6(b). Only the ``experiment`` commands expose them on
the command line (``train`` does not); the Python API takes them by their own names, as
it does the runtime settings (``preset("cpu", td_steps=3)``). A run folder's
``config.json`` keeps them under ``experimental``; one written before 0.4, with them at
the top level, is read into it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Literal, get_args

from doctor_rl.core.records import COUNT_MAX
from doctor_rl.doctor.value import VALUE_HEADS

ValueEnd = Literal["episode", "termination"]
ReconLoss = Literal["all", "masked"]


@dataclass
class ExperimentalConfig:
    # The value head's design: a name in doctor_rl.doctor.value.VALUE_HEADS ("causal",
    # the default; "paper" and "iql" kept for ablation; METHOD.md §4).
    value_design: str = "causal"
    # Where q's target is the reward alone: "episode" = every episode end of the data
    # (the return token stops there too), "termination" = only true terminations.
    # "episode" by default: the return token is the return to the end of the data's
    # episode, so q must be too (at γ = 1 a truncated episode has no other anchor).
    value_end: ValueEnd = "episode"
    # Lower-bound the TD target by the data's return-to-go (Monte-Carlo floor, as in
    # MCAC, Wilcox et al. 2022): anchors q to returns the data shows are reachable.
    value_mc_floor: bool = False
    # n of the n-step TD target (1: Eq. 5 as written): the data's rewards of n steps,
    # then the EMA target's q at the K-step view n steps later (doctor_rl.doctor.value);
    # a chain that meets its episode's end first is the return-to-go (Monte Carlo). 1000
    # (0.4), chosen by measurement (docs/method.md, "The TD target's length"): one step
    # moves value back one step per target update, which at γ = 1 over 1000-step episodes
    # left q unable to rank states (ρ 0.34 → 0.87 on hopper-medium-replay).
    td_steps: int = 1000
    # Reconstruction loss over "all" valid tokens (MTM) or only the "masked" ones.
    recon_loss: ReconLoss = "all"
    # Issue 38 item 6(b), beyond the paper: Q-align DT's ordering term (Yang & Zhang,
    # ICML 2026) on Doctor's transformer. Each window's return tokens are shifted by one
    # draw of N(0, order_noise²) (in units of the data's best return) and the action
    # predicted under the shift must not have a lower q (the value head held fixed) than
    # the one under the data's tokens when the shift is up, nor higher when it is down.
    # 0 (default): off, and no random numbers are drawn (doctor_rl.doctor.network.order_loss).
    order_weight: float = 0.0
    order_noise: float = 0.5

    def __post_init__(self) -> None:
        for name, allowed in (
            ("value_design", tuple(VALUE_HEADS)),
            ("value_end", get_args(ValueEnd)),
            ("recon_loss", get_args(ReconLoss)),
        ):
            value = getattr(self, name)
            if value not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {value!r}")
        if not isinstance(self.value_mc_floor, bool):
            raise ValueError(f"value_mc_floor must be true or false, got {self.value_mc_floor!r}")
        steps = self.td_steps
        if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= COUNT_MAX:
            raise ValueError(f"td_steps must be a positive integer ≤ {COUNT_MAX}, got {steps!r}")
        if not (math.isfinite(self.order_weight) and self.order_weight >= 0):
            raise ValueError(f"order_weight must be finite and ≥ 0, got {self.order_weight!r}")
        if not (math.isfinite(self.order_noise) and self.order_noise > 0):
            raise ValueError(
                f"order_noise must be a finite positive number, got {self.order_noise!r}"
            )


EXPERIMENTAL_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(ExperimentalConfig))
