"""The value head and its TD loss (paper 3.2, Eq. 5; METHOD.md §4).

Three designs, chosen by ``TrainConfig.value_design``:

- ``causal`` (default): ``Q(z_t, a_t)`` on the latent of the model's *value pass*
  (:meth:`MaskedTrajectoryModel.value_latents`: no return tokens, causal
  attention), with the action given explicitly. It meets both requirements of
  METHOD.md §4: q never sees a return token (so it cannot echo the requested R),
  and q at step t never sees the future of t (there is none at inference). Each
  candidate action gets its own q from one shared history latent.
- ``paper``: the literal reading, ``Q(τ^z_t, a_t)`` on the reconstruction pass's
  decoder latent of the state token, which has attended to the return tokens (and,
  in training, to the future). Kept for ablation; it violates both requirements.
- ``iql``: like the released code, IQL-style twin Q and a V head on *detached*
  value-pass latents (no TD gradient reaches the transformer): V by expectile
  regression on ``min(Q̄)``, Q by MSE on ``r + γ V(next)``.

Eq. 5 is applied at every valid step of a window whose successor exists in the
episode, the window's last position included (METHOD.md §4 item 3: that is where the
double check reads q). The bootstrap of position j is the EMA target's value at
position j of the window shifted by one step (the sampler draws the step after the
window), so every position learns from a view of its own length, and the last one
from exactly the K-step view acting uses. A terminal step's target is its reward; a
step whose successor is not in the data (a truncated episode's last step, with
``value_end="termination"``) has no target. With ``TrainConfig.td_steps = n > 1`` the
target is the n-step return inside the window (as the released code does): the
rewards of up to n steps, then the bootstrap; a chain cut short bootstraps from the
value of the step where it stops.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from doctor_rl.config import ValueDesign


def expectile_loss(diff: Tensor, expectile: float) -> Tensor:
    """``L_2^ν(u) = |ν − 1(u < 0)| u²`` (paper Eq. 5), elementwise."""
    weight = torch.where(diff < 0, 1.0 - expectile, expectile)
    return weight * diff.square()


class _QNetwork(nn.Module):
    """One hidden ReLU layer (paper D.2) on ``[latent ‖ action]``."""

    def __init__(self, width: int, act_dim: int, hidden: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(width + act_dim, hidden), nn.ReLU(), nn.Linear(hidden, 1)
        )

    def forward(self, latent: Tensor, action: Tensor) -> Tensor:
        return self.net(torch.cat([latent, action], dim=-1)).squeeze(-1)  # type: ignore[no-any-return]


class ValueHead(nn.Module):
    def __init__(self, design: ValueDesign, width: int, act_dim: int, hidden: int):
        super().__init__()
        self.design = design
        self.q1 = _QNetwork(width, act_dim, hidden)
        self.q2 = _QNetwork(width, act_dim, hidden) if design == "iql" else None
        self.v = (
            nn.Sequential(nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, 1))
            if design == "iql"
            else None
        )

    def q(self, latent: Tensor, action: Tensor) -> Tensor:
        """The action value used by the double check (twin minimum for ``iql``)."""
        if self.design == "iql":
            latent = latent.detach()
            assert self.q2 is not None
            return torch.minimum(self.q1(latent, action), self.q2(latent, action))
        return self.q1(latent, action)  # type: ignore[no-any-return]

    def state_value(self, latent: Tensor) -> Tensor:
        assert self.v is not None
        return self.v(latent.detach()).squeeze(-1)  # type: ignore[no-any-return]


def td_pairs(
    mask: Tensor, terminations: Tensor, next_mask: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Which steps get a TD target: (bootstrapped from t+1, terminal) masks, (B, K).
    ``next_mask`` (B,): the step after the window exists; then the last position is
    bootstrapped too (None: it is not, as for a window with nothing after it)."""
    successor = torch.zeros_like(mask)
    successor[:, :-1] = mask[:, 1:]
    if next_mask is not None:
        successor[:, -1] = next_mask
    bootstrap = mask & successor & ~terminations
    terminal = mask & terminations
    return bootstrap, terminal


def nstep_targets(
    rewards: Tensor,
    value: Tensor,
    bootstrap: Tensor,
    terminal: Tensor,
    discount: float,
    steps: int,
) -> Tensor:
    """n-step TD targets inside the window, (B, K); ``value`` is the EMA target's value
    of every step: (B, K + 1), column j the value of the window's step j, column K that
    of the step after the window (column 0 is never read), or (B, K) when no position
    past the window is bootstrapped. From position t: add ``γ^m r_{t+m}`` for
    m = 0 … n − 1, stop at a terminal step (no bootstrap), bootstrap
    ``γ^(m+1) value_{t+m+1}`` after n steps or at the window's last position, and where
    the chain reaches a step j without a target first (its successor is not in the
    data) bootstrap from ``value_j`` in place of ``r_j`` onwards. Positions without a
    target (neither ``bootstrap`` nor ``terminal``) get 0 and are masked out by the caller."""
    if steps < 1:
        raise ValueError(f"td_steps must be ≥ 1, got {steps}")
    context = rewards.shape[1]
    if value.shape[1] == context and bool(bootstrap[:, -1].any()):
        raise ValueError(
            "the window's last position is bootstrapped: value needs the step after "
            f"the window (K + 1 = {context + 1} columns), got {context}"
        )
    index = torch.arange(context, device=rewards.device)

    def ahead(x: Tensor, m: int) -> Tensor:
        """``x`` at position t + m for every t, clamped to ``x``'s last column where
        t + m is past it (never read: a chain stops at the window's end)."""
        return x[:, torch.clamp(index + m, max=x.shape[1] - 1)]

    target = torch.zeros_like(rewards)
    zero = torch.zeros_like(rewards)
    acc = zero
    scale = torch.ones((), dtype=rewards.dtype, device=rewards.device)
    alive = bootstrap | terminal
    # One pass per chain step m, every start position t at once: position j = t + m.
    for m in range(min(steps, context)):
        reward, ends_here = ahead(rewards, m), ahead(terminal, m)
        goes_on_here = ahead(bootstrap, m)
        last = (index + m + 1 >= context) | (m == steps - 1)
        acc = acc + torch.where(alive, scale * reward, zero)
        target = torch.where(alive & ends_here, acc, target)
        goes_on = alive & goes_on_here
        target = torch.where(goes_on & last, acc + scale * discount * ahead(value, m + 1), target)
        cut = alive & ~ends_here & ~goes_on_here  # the window ends at j (m > 0)
        target = torch.where(cut, acc - scale * reward + scale * ahead(value, m), target)
        alive = goes_on & ~last
        scale = scale * discount
    return target


def td_loss(
    head: ValueHead,
    target_head: ValueHead,
    latents: Tensor,
    actions: Tensor,
    rewards: Tensor,
    mask: Tensor,
    terminations: Tensor,
    discount: float,
    expectile: float,
    *,
    next_target_latents: Tensor,
    next_actions: Tensor,
    next_mask: Tensor,
    target_latents: Tensor | None = None,
    floor: Tensor | None = None,
    steps: int = 1,
) -> dict[str, Tensor]:
    """Eq. 5 over a batch of windows. ``latents`` (B, K, width) from the online model;
    ``next_target_latents`` from the EMA target (no gradient) over the window shifted by
    one step, whose actions are ``next_actions`` (B, K, act_dim) and whose last step
    exists where ``next_mask`` (B,); ``target_latents``: the target over the window
    itself (``iql`` only: its V regresses on the target's Q of the same step).
    ``terminations`` marks the steps whose target is their reward alone; ``floor``
    (B, K), if given, lower-bounds every target (the data's return-to-go: a Monte-Carlo
    floor); ``steps`` is the n of the n-step target (1: Eq. 5 as written)."""
    bootstrap, terminal = td_pairs(mask, terminations, next_mask)
    used = bootstrap | terminal
    count = used.sum().clamp(min=1)
    zero = torch.zeros((), device=latents.device)
    with torch.no_grad():
        if head.design == "iql":
            successor = target_head.state_value(next_target_latents)
        else:
            successor = target_head.q(next_target_latents, next_actions)
        # column j + 1: the value of position j's successor (the shifted window's j)
        value = torch.cat([torch.zeros_like(successor[:, :1]), successor], dim=1).float()
        target = nstep_targets(rewards, value, bootstrap, terminal, discount, steps)
        if floor is not None:
            target = torch.maximum(target, floor.float())
    if head.design == "iql":
        assert head.q2 is not None and target_latents is not None
        detached = latents.detach()
        with torch.no_grad():
            target_q = target_head.q(target_latents, actions).float()
        v = head.state_value(latents).float()
        v_loss = (expectile_loss(target_q - v, expectile) * used).sum() / count
        q1 = head.q1(detached, actions).float()
        q2 = head.q2(detached, actions).float()
        q_loss = (((target - q1).square() + (target - q2).square()) * used).sum() / count
        return {"td": v_loss + q_loss, "q_mean": (torch.minimum(q1, q2) * used).sum() / count}
    q = head.q(latents, actions).float()
    loss = (expectile_loss(target - q, expectile) * used).sum() / count
    return {"td": loss if used.any() else zero, "q_mean": (q.detach() * used).sum() / count}
