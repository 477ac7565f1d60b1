"""Doctor = the masked trajectory model + the value head, and the losses of Eq. 6.

:class:`Doctor` holds both networks; :func:`joint_loss` is the training objective
``L(θ, φ) = L_recon(θ) + L_TD(φ)`` on one batch of windows. Normalisation
statistics (:class:`doctor_rl.data.normalization.Normalization`) come from the
training data only and travel with the checkpoint.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from doctor_rl.config import ModelConfig, TrainConfig
from doctor_rl.data.normalization import Normalization
from doctor_rl.doctor.model import MaskedTrajectoryModel, fed_return_tokens, inference_view
from doctor_rl.doctor.value import ValueHead, td_loss, td_pairs, value_head


class Doctor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, context: int, model: ModelConfig, design: str):
        super().__init__()
        self.transformer = MaskedTrajectoryModel(obs_dim, act_dim, context, model)
        self.value_head: ValueHead = value_head(design, model.width, act_dim, model.value_width)

    def value_inputs(
        self,
        recon: dict[str, Tensor] | None,
        states: Tensor,
        actions: Tensor,
        timesteps: Tensor,
    ) -> Tensor:
        """The latents q is computed from: the value pass, or (``paper``) the
        reconstruction pass's state-token latents."""
        if self.value_head.reads_reconstruction:
            assert recon is not None
            return recon["latents"][:, :, 1]
        return self.transformer.value_latents(states, actions, timesteps)

    def candidate_values(
        self,
        returns: Tensor,
        states: Tensor,
        actions: Tensor,
        timesteps: Tensor,
        position: int,
        candidate_actions: Tensor,
        recon_state_latents: Tensor | None = None,
    ) -> Tensor:
        """q of each candidate action at window position ``position`` (the double check).

        ``returns``: (E·N, K), one row per candidate; ``states``, ``actions``,
        ``timesteps``: the E shared histories; ``candidate_actions``: (E·N, act_dim).
        With the ``causal`` (and ``iql``) design the return tokens are not used at all
        and one value pass per history serves its N candidates. ``paper`` reads the
        reconstruction pass's state latent at ``position``: pass it
        (``recon_state_latents``, (E·N, width), from :meth:`predict_at`) or it is computed.
        """
        repeats = returns.shape[0] // states.shape[0]
        if self.value_head.reads_reconstruction:
            if recon_state_latents is None:
                visible = torch.from_numpy(inference_view(self.transformer.context, position)).to(
                    states.device
                )
                recon_state_latents = self.transformer.predict_at(
                    returns,
                    states.repeat_interleave(repeats, 0),
                    actions.repeat_interleave(repeats, 0),
                    timesteps.repeat_interleave(repeats, 0),
                    visible,
                    position,
                )["state_latents"]
            latent = recon_state_latents.float()  # (bf16 under autocast)
        else:
            history = self.transformer.value_latents(states, actions, timesteps)[:, position]
            latent = history.repeat_interleave(repeats, 0)
        return self.value_head.q(latent, candidate_actions)


def _masked_mse(prediction: Tensor, target: Tensor, weight: Tensor) -> Tensor:
    error = (prediction.float() - target).square()
    if error.dim() == 3:
        error = error.mean(-1)
    return (error * weight).sum() / weight.sum().clamp(min=1)


def _weighted_recon(losses: dict[str, Tensor], config: TrainConfig) -> Tensor:
    """The three reconstruction terms weighted by ``config.recon_weights`` (returns,
    states, actions); at the default (1, 1, 1) the plain sum of Eq. 6."""
    w_return, w_state, w_action = config.recon_weights
    return (
        w_return * losses["recon_return"]
        + w_state * losses["recon_state"]
        + w_action * losses["recon_action"]
    )


def shifted_window(batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """(returns, states, actions, timesteps) of each window shifted by n steps (the
    sampler's ``next_*``, n = ``TrainConfig.td_steps``; zeros where the episode ends
    first). Its position j is the step n after position j, and its last position the
    K-step view the double check reads q from."""
    return tuple(batch[f"next_{k}"] for k in ("returns_to_go", "states", "actions", "timesteps"))  # type: ignore[return-value]


def order_loss(
    doctor: Doctor,
    recon: dict[str, Tensor],
    latents: Tensor,
    batch: dict[str, Tensor],
    visible: Tensor,
    config: TrainConfig,
    q_unit: float,
) -> Tensor:
    """Q-align DT's ordering term (Yang & Zhang, ICML 2026; ``TrainConfig.order_weight``)
    on Doctor: every window's return tokens move by one draw ``c ~ N(0, σ²)``
    (``order_noise``, in units of the data's best return), the model proposes the actions
    again, and ``softplus(−sign(c) · (q(z, â_c) − q(z, â)) / q_unit)`` is averaged over
    the valid positions whose action the model had to predict. ``z`` (the return-blind
    value latents) and ``â`` (the actions under the data's tokens) are held fixed, and
    the caller takes this term's gradient for the transformer only, so it trains the
    return token's effect on the proposed action, not q. ``q_unit``: the std of the
    scaled return-to-go, so the margin is in the TD term's unit."""
    returns, mask = batch["returns_to_go"], batch["mask"]
    shift = config.experimental.order_noise * torch.randn(
        returns.shape[0], 1, device=returns.device
    )
    moved = doctor.transformer(
        (returns + shift) * mask, batch["states"], batch["actions"], batch["timesteps"], visible
    )
    hidden = torch.ones(3 * returns.shape[1], dtype=torch.bool, device=returns.device)
    hidden[visible] = False  # ``visible``: the indices of the tokens the model sees
    where = (mask & hidden.view(-1, 3)[None, :, 2]).float()
    fixed = latents.detach()
    q_data = doctor.value_head.q(fixed, recon["actions"].detach()).float()
    q_moved = doctor.value_head.q(fixed, moved["actions"]).float()
    margin = torch.sign(shift) * (q_moved - q_data) / q_unit
    return (F.softplus(-margin) * where).sum() / where.sum().clamp(min=1)


def joint_loss(
    doctor: Doctor,
    target: Doctor,
    batch: dict[str, Tensor],
    visible: Tensor,
    config: TrainConfig,
    expectile: float,
    td: bool = True,
    td_unit: float = 1.0,
    q_unit: float = 1.0,
) -> dict[str, Tensor]:
    """Eq. 6 on one batch: reconstruction (Eq. 4, MSE on normalised tokens, equal weight
    per modality) plus the TD loss (Eq. 5) divided by ``td_unit``
    (:meth:`Normalization.td_loss_unit`) and weighted by ``config.td_weight``. The
    reconstruction counts every valid token, visible or masked, as MTM's
    ``forward_loss`` does (``recon_loss="masked"``: only the masked ones). ``td=False``:
    the reconstruction alone (MTM). Besides the logged terms: ``recon`` and ``td_term``,
    the two summands of ``loss``, and ``td_share_loss``, the second's share of it."""
    returns, states = batch["returns_to_go"], batch["states"]
    actions, timesteps, mask = batch["actions"], batch["timesteps"], batch["mask"]
    recon = doctor.transformer(returns, states, actions, timesteps, visible)
    context = states.shape[1]
    counted = torch.ones(3 * context, dtype=torch.bool, device=states.device)
    if config.experimental.recon_loss == "masked":
        counted[visible] = False
    counted = counted.view(context, 3)
    valid = mask.float()
    losses = {
        "recon_return": _masked_mse(
            recon["returns"],
            fed_return_tokens(returns, timesteps, doctor.transformer.config),
            valid * counted[:, 0],
        ),
        "recon_state": _masked_mse(recon["states"], states, valid * counted[:, 1]),
        "recon_action": _masked_mse(recon["actions"], actions, valid * counted[:, 2]),
    }
    if not td:  # MTM: the same model and loss, without the TD term
        zero = torch.zeros((), device=states.device)
        losses["td"], losses["q_mean"] = zero, zero
        losses["loss"] = _weighted_recon(losses, config)
        return losses
    latents = doctor.value_inputs(recon, states, actions, timesteps)
    shifted = shifted_window(batch)
    with torch.no_grad():
        reads_recon = doctor.value_head.reads_reconstruction
        target_recon = target.transformer(*shifted, visible) if reads_recon else None
        next_target_latents = target.value_inputs(target_recon, *shifted[1:])
        here = (
            target.value_inputs(None, states, actions, timesteps)
            if doctor.value_head.needs_target_latents
            else None
        )
    temporal = window_td(
        doctor, target, batch, latents, next_target_latents, config, expectile, here
    )
    losses["td"] = temporal["td"] / td_unit
    losses["q_mean"] = temporal["q_mean"].detach()
    losses["recon"] = _weighted_recon(losses, config)
    losses["td_term"] = config.td_weight * losses["td"]
    losses["loss"] = losses["recon"] + losses["td_term"]
    if config.experimental.order_weight > 0:
        order = order_loss(doctor, recon, latents, batch, visible, config, q_unit)
        losses["order_term"] = config.experimental.order_weight * order
        losses["loss"] = losses["loss"] + losses["order_term"]
    losses["td_share_loss"] = (losses["td_term"] / losses["loss"].clamp(min=1e-30)).detach()
    return losses


def window_td(
    doctor: Doctor,
    target: Doctor,
    batch: dict[str, Tensor],
    latents: Tensor,
    next_target_latents: Tensor,
    config: TrainConfig,
    expectile: float,
    here: Tensor | None = None,
) -> dict[str, Tensor]:
    """Eq. 5 on a batch of windows (:func:`doctor_rl.doctor.value.td_loss`), for any model with
    Doctor's value head: ``latents`` the online model's value latents of the window,
    ``next_target_latents`` the EMA target's of the window shifted by ``td_steps``,
    ``here`` the target's of the window itself (``iql`` only)."""
    ends = (
        "ahead_episode_ends" if config.experimental.value_end == "episode" else "ahead_terminations"
    )
    bootstrap, terminal = td_pairs(batch["mask"], batch["next_mask"], batch[ends])
    return td_loss(
        doctor.value_head,
        target.value_head,
        latents,
        batch["actions"],
        batch["ahead_rewards"],
        bootstrap,
        terminal,
        config.discount,
        expectile,
        next_target_latents=next_target_latents,
        next_actions=batch["next_actions"],
        target_latents=here,
        floor=batch["returns_to_go"] if config.experimental.value_mc_floor else None,
        steps=config.experimental.td_steps,
    )


# The target is only ever run for the bootstrap: its reconstruction heads are never read,
# and with a value-pass design (``causal``, ``iql``) neither is its mask token.
_UNREAD_BY_TARGET = (
    "transformer.return_head.",
    "transformer.state_head.",
    "transformer.action_head.",
)


def target_parameter_names(doctor: Doctor) -> list[str]:
    """The parameters the EMA target's bootstrap pass reads, in ``named_parameters`` order."""
    reads_recon = doctor.value_head.reads_reconstruction
    unread = _UNREAD_BY_TARGET + (() if reads_recon else ("transformer.mask_token",))
    return [name for name, _ in doctor.named_parameters() if not name.startswith(unread)]


@torch.no_grad()
def ema_update(target: Doctor, online: Doctor, rate: float) -> None:
    """Polyak averaging ``θ̄ ← (1 − rate) θ̄ + rate θ`` of the parameters the target reads
    (:func:`target_parameter_names`; the others keep their initial copy), as one
    ``_foreach_lerp_`` over all of them."""
    names = target_parameter_names(online)
    mine, theirs = dict(target.named_parameters()), dict(online.named_parameters())
    torch._foreach_lerp_([mine[n] for n in names], [theirs[n] for n in names], rate)


@torch.no_grad()
def value_calibration(
    doctor: Doctor, batch: dict[str, Tensor], norm: Normalization
) -> dict[str, float]:
    """How q(s_t, a_t) of the data's own actions compares with the data's return-to-go,
    over every valid step of a batch of windows (return units): Spearman's ρ, the mean
    of q − R and of |q − R| divided by the dataset's return range. A diagnostic of the
    value head (for ``paper``, q sees R itself, so it is not reported)."""
    if doctor.value_head.reads_reconstruction:  # q sees R itself
        return {}
    latents = doctor.value_inputs(None, batch["states"], batch["actions"], batch["timesteps"])
    q = doctor.value_head.q(latents, batch["actions"]).float()
    valid = batch["mask"]
    token = norm.token
    q_values = token.unscaled(q[valid]).cpu().numpy().astype(np.float64)
    returns = token.unscaled(batch["returns_to_go"][valid]).cpu().numpy().astype(np.float64)
    return value_errors(q_values, returns, norm) | {"steps": float(valid.sum())}


def value_errors(
    q_values: np.ndarray, returns: np.ndarray, norm: Normalization
) -> dict[str, float]:
    """How q (return units) compares with the realised returns of the same steps:
    Spearman's ρ, the mean of q − R, and the mean |q − R| divided by the dataset's
    return range."""
    from doctor_rl.core.stats import spearman

    span = max(norm.dataset_return_max - norm.dataset_return_min, 1e-9)
    return {
        "spearman": spearman(q_values, returns),
        "mean_q_minus_return": float((q_values - returns).mean()),
        "mean_abs_error_over_range": float(np.abs(q_values - returns).mean() / span),
    }
