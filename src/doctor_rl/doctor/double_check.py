"""The double check at inference (paper 3.3, Eq. 7–8, Algorithm 1; METHOD.md §5).

At every step, for each environment: sample N returns uniformly in
``[R_t − δ, R_t + δ]`` (Eq. 7), build N windows that differ only in the current
return token, get N candidate actions from one reconstruction pass and their q
from the value head, execute ``argmin_i |q_i − R_t|`` (Eq. 8, ``alignment``) or
``argmax_i q_i`` (``max``, what the released code runs), or draw ``i`` with
probability ``∝ exp(β q_i)`` (``boltzmann``, Eq. 9: online exploration, q on the
normalised value scale), then update the target ``R_{t+1} = (R_t − r_t) / γ``.

The selection rule and the candidate windows are looked up by name in two small
registries (:mod:`doctor_rl.doctor.selection`). The
core registers what the paper and the released code use; the experiments' controls
(a uniform draw, "ask for R + c", windows whose past return tokens move with the
candidate) live in :mod:`doctor_rl.experiments.controls`.

All candidates of all environments go through the model as one batch. The
current step sits at window position ``p = min(t, K − 1)``; early in an episode
the window simply holds fewer steps (positions after ``p`` are masked), exactly
the inference view the model is trained on.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from doctor_rl.data.normalization import Normalization
from doctor_rl.data.return_token import ReturnToken
from doctor_rl.doctor.model import inference_view
from doctor_rl.doctor.network import Doctor
from doctor_rl.doctor.selection import (
    Choice,
    boltzmann_choice,
    candidate_windows,
    register_candidate_windows,
    register_selection_rule,
    selection_rule,
)
from doctor_rl.history import ReturnConditionedHistory

__all__ = [
    "BatchedDoctorPolicy",
    "DoubleCheckConfig",
    "boltzmann_choice",
    "candidate_return_windows",
    "register_candidate_windows",
    "register_selection_rule",
]


# More candidates than this are one state's batch no machine holds (N × K × 3 tokens).
CANDIDATES_MAX = 65_536


@dataclass(frozen=True)
class DoubleCheckConfig:
    num_candidates: int = 300  # N (paper: 300); 1 turns the double check off (MTM's evaluation)
    return_window: float | None = None  # δ in return units; None: fraction × dataset max
    # δ as a fraction of the dataset's max return. The paper gives none; 0.5 (0.4, was
    # 0.05) by measurement: at 5% the N candidates are one action, at 50% their realised
    # returns differ inside the support (docs/method.md, "δ and the candidate windows").
    return_window_fraction: float = 0.5
    # A registered selection rule: alignment = argmin |q − R| (paper), max = argmax q
    # (released code), boltzmann = draw i ∝ exp(β q_i / return scale) (Eq. 9, the
    # online explorer); the controls of doctor_rl.experiments.controls add random and
    # offset±c (a rule with an argument is named with it: "offset+13").
    mode: str = "alignment"
    beta: float = 100.0  # β of the Boltzmann selection, on the normalised value scale (paper)
    values: bool = True  # compute q (False: MTM, which has no value head; needs N = 1)
    # What a candidate's return changes in its window, a registered name: "current"
    # (only the current return token; the past ones keep the history's targets). The
    # control "shifted" is in doctor_rl.experiments.controls.
    candidate_history: str = "current"
    # bf16 autocast of the reconstruction pass that proposes the N actions (≈ 1.5–2×
    # faster at N ≥ 32 here). Off by default: bf16 rounds the candidate actions to ≈ 3
    # digits, more than ±δ moves them, so their differences become rounding noise
    # (docs/log/v0.1.md). The value pass and the choice are always fp32 (see ``act``).
    bf16: bool = False

    def __post_init__(self) -> None:
        def refuse(field: str, value: object, allowed: str) -> None:
            raise ValueError(f"DoubleCheckConfig.{field} must be {allowed}, got {value!r}")

        selection_rule(self.mode)  # refuses an unknown rule, naming the registered ones
        candidate_windows(self.candidate_history)  # refuses an unknown name, naming the known
        if (
            isinstance(self.num_candidates, bool)
            or not isinstance(self.num_candidates, int)
            or not 1 <= self.num_candidates <= CANDIDATES_MAX
        ):
            refuse(
                "num_candidates", self.num_candidates, f"an integer ≥ 1 (and ≤ {CANDIDATES_MAX})"
            )
        if self.return_window is not None and not (
            math.isfinite(self.return_window) and self.return_window > 0
        ):
            refuse("return_window", self.return_window, "a finite number > 0 (or None)")
        if not (math.isfinite(self.return_window_fraction) and self.return_window_fraction >= 0):
            refuse("return_window_fraction", self.return_window_fraction, "finite and ≥ 0")
        if not (math.isfinite(self.beta) and self.beta >= 0):
            refuse("beta", self.beta, "finite and ≥ 0")
        if not self.values and self.num_candidates != 1:
            raise ValueError("without values (MTM) there is nothing to choose by: use N = 1")

    def delta(self, normalization: Normalization) -> float:
        if self.return_window is not None:
            return self.return_window
        return self.return_window_fraction * abs(normalization.dataset_return_max)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def candidate_return_windows(
    returns: torch.Tensor,
    candidates: np.ndarray,
    target: np.ndarray,
    p: int,
    token: ReturnToken,
    discount: float,
    history: str = "current",
) -> torch.Tensor:
    """The return tokens of the N candidate windows of each of E environments, built by
    the registered windows ``history`` names.

    ``returns`` (E, K) is the normalised window of the history, ``candidates`` (E, N)
    the candidate returns, ``target`` (E,) the current target; rows come out
    environment-major, (E·N, K)."""
    return candidate_windows(history)(returns, candidates, target, p, token, discount)


class BatchedDoctorPolicy(ReturnConditionedHistory):
    """The double-check policy for E environments stepped in lockstep.

    Each environment draws its candidates (and, for a rule that draws, such as
    ``boltzmann``, its choice) from a random stream of its own (``seed``, environment index),
    so what one episode does depends on its own stream only: ``act(obs, active)`` skips
    the environments whose episode has ended (no model work for them) and the others'
    actions are the ones they would get with every environment still running."""

    def settings(self) -> dict[str, Any] | None:
        return self.config.to_dict()

    def __init__(
        self,
        doctor: Doctor,
        normalization: Normalization,
        discount: float,
        target_returns: np.ndarray,
        config: DoubleCheckConfig,
        seed: int = 0,
    ):
        self.doctor = doctor.eval()
        self.config = config
        model = doctor.transformer
        super().__init__(
            model.obs_dim, model.act_dim, model.context, normalization, discount, target_returns
        )
        self.rngs = [np.random.default_rng([seed, i]) for i in range(self.num_envs)]
        self._rule = selection_rule(config.mode)

    def _rows(self, active: np.ndarray | None) -> np.ndarray:
        """The environments to compute: the active ones, at least two when there are two
        (a one-row batch takes another kernel path, whose last digits differ)."""
        rows = np.arange(self.num_envs) if active is None else np.flatnonzero(active)
        if rows.size == 1 and self.num_envs > 1:
            rows = np.sort(np.append(rows, (rows[0] + 1) % self.num_envs))
        return rows

    @torch.no_grad()
    def act(self, observations: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        """Actions (E, act_dim) for the current observations (E, obs_dim); ``active``
        (E,) bool: the environments still running (default: all). An inactive one gets
        zeros and costs nothing."""
        self._record_state(observations)
        device = next(self.doctor.parameters()).device
        e, n, k = self.num_envs, self.config.num_candidates, self.context
        rows = self._rows(active)
        picked = np.zeros((e, self.act_dim), dtype=np.float32)
        if rows.size == 0:
            self._record_action(picked)
            return picked
        returns, states, actions, timesteps, p = self.window(device)
        index = torch.from_numpy(rows).to(device)
        returns, states, actions, timesteps = (
            x.index_select(0, index) for x in (returns, states, actions, timesteps)
        )
        target = self.current_targets[rows]
        if n == 1:
            candidates = target[:, None]
        else:
            delta = self.config.delta(self.norm)
            draws = np.stack([self.rngs[i].uniform(-delta, delta, size=n) for i in rows])
            candidates = target[:, None] + draws
        visible = torch.from_numpy(inference_view(k, p)).to(device)

        def repeat(x: torch.Tensor) -> torch.Tensor:
            return x.repeat_interleave(n, dim=0)

        candidate_returns = candidate_return_windows(
            returns,
            candidates,
            target,
            p,
            self.token,
            self.discount,
            self.config.candidate_history,
        )
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=self.config.bf16):
            recon = self.doctor.transformer.predict_at(
                candidate_returns, repeat(states), repeat(actions), repeat(timesteps), visible, p
            )
            candidate_actions = recon["actions"].float()  # (R·N, act_dim)
        chosen = np.zeros(rows.size, dtype=np.int64)
        q: np.ndarray | None = None
        if self.config.values:
            # The value pass and the choice run in fp32 whatever ``bf16`` says: the N
            # candidates' q differ by far less than bf16's resolution (≈ 3 digits),
            # and in bf16 they tie at most steps (docs/log/v0.1.md, q resolution).
            # One value pass per history serves all N candidates, so this costs little.
            # (``paper`` design: its latents come from the reconstruction pass above.)
            with torch.autocast(device.type, enabled=False):
                q_normed = self.doctor.candidate_values(
                    candidate_returns,
                    states,
                    actions,
                    timesteps,
                    p,
                    candidate_actions,
                    recon_state_latents=recon["state_latents"],
                ).float()
            q = self.token.unscaled(q_normed.view(rows.size, n).cpu().numpy().astype(np.float64))
            chosen = self._choose(rows, q, candidates, target)
        all_actions = candidate_actions.view(rows.size, n, -1).cpu().numpy()
        picked[rows] = all_actions[np.arange(rows.size), chosen]
        if active is not None:
            picked[~np.asarray(active, dtype=bool)] = 0.0  # a row computed only as padding
        self._remember(rows, candidates, q, chosen, all_actions)
        self._record_action(picked)
        return picked

    def _choose(
        self, rows: np.ndarray, q: np.ndarray, candidates: np.ndarray, target: np.ndarray
    ) -> np.ndarray:
        """The selection rule (``config.mode``) over each computed row's N candidates."""
        rule, argument = self._rule
        choice = Choice(
            q=q,
            candidates=candidates,
            target=target,
            rngs=[self.rngs[i] for i in rows],
            beta=self.config.beta,
            token=self.token,
            argument=argument,
        )
        chosen: np.ndarray = rule(choice)
        return chosen

    def _remember(
        self,
        rows: np.ndarray,
        candidates: np.ndarray,
        q: np.ndarray | None,
        chosen: np.ndarray,
        all_actions: np.ndarray,
    ) -> None:
        """``last_q`` / ``last_candidates`` for every environment (E rows; NaN, or index
        0, for those not computed this step)."""
        e, n = self.num_envs, candidates.shape[1]

        def full(values: np.ndarray, fill: float) -> np.ndarray:
            out = np.full((e, *values.shape[1:]), fill, dtype=values.dtype)
            out[rows] = values
            return out

        chosen_all = full(chosen, 0)
        self.last_candidates = {"returns": full(candidates, np.nan), "chosen": chosen_all}
        if q is None:  # MTM: no value head, one candidate (the target)
            self.last_q = np.full(e, np.nan)
            return
        self.last_q = full(q[np.arange(rows.size), chosen], np.nan)
        self.last_candidates["q"] = full(q, np.nan)
        self.last_candidates["actions"] = full(all_actions, np.nan)
        assert self.last_candidates["q"].shape == (e, n)
