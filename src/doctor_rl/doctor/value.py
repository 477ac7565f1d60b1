"""The value head and its TD loss (paper 3.2, Eq. 5; METHOD.md §4).

Three designs, chosen by ``TrainConfig.value_design``, each a head class registered in
:data:`VALUE_HEADS`:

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

Eq. 5 is applied at every valid step of a window whose chain has a target, the
window's last position included (METHOD.md §4 item 3: that is where the double check
reads q). With ``TrainConfig.td_steps = n`` the target of position j is the data's
discounted reward sum over steps j … j + n − 1 of its episode plus ``γ^n`` times the EMA
target's value at position j of the window shifted by n steps (the sampler draws it), so
every position learns from a view of its own length, and the last one from exactly the
K-step view acting uses. n = 1 is Eq. 5 as written; a larger n carries the return n steps
per target update instead of one (at γ = 1 over episodes of 1000 steps, one step per
update does not reach the start of an episode within a training run). A chain that
meets an episode end (``value_end="episode"``) or a termination (``"termination"``)
before step j + n has the reward sum alone as its target (n ≥ the episode's length: the
Monte-Carlo return); a chain that leaves the data otherwise (a truncated episode with
``value_end="termination"``) has no target.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from torch import Tensor, nn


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
    """The ``causal`` design (the default): one Q network on the value pass's latents,
    trained by Eq. 5's expectile regression; its TD gradient reaches the transformer.

    A design is a subclass registered in :data:`VALUE_HEADS` by its ``name``; what the
    rest of Doctor asks of it are the class attributes below and :meth:`q`,
    :meth:`successor_value` and :meth:`loss`."""

    name: ClassVar[str] = "causal"
    # q reads the reconstruction pass's state latents (which saw the return tokens)
    # instead of the return-blind value pass: ``paper``.
    reads_reconstruction: ClassVar[bool] = False
    # The loss needs the EMA target's latents of the window itself (``iql``'s V target).
    needs_target_latents: ClassVar[bool] = False

    def __init__(self, width: int, act_dim: int, hidden: int):
        super().__init__()
        self.q1 = _QNetwork(width, act_dim, hidden)

    def q(self, latent: Tensor, action: Tensor) -> Tensor:
        """The action value used by the double check."""
        return self.q1(latent, action)  # type: ignore[no-any-return]

    def successor_value(self, next_latents: Tensor, next_actions: Tensor) -> Tensor:
        """What the bootstrap reads at the step n later (this head as the EMA target)."""
        return self.q(next_latents, next_actions)

    def loss(
        self,
        target_head: ValueHead,
        latents: Tensor,
        actions: Tensor,
        target: Tensor,
        used: Tensor,
        count: Tensor,
        expectile: float,
        target_latents: Tensor | None,
    ) -> dict[str, Tensor]:
        """Eq. 5 against the TD targets ``target`` at the ``used`` positions."""
        q = self.q(latents, actions).float()
        loss = (expectile_loss(target - q, expectile) * used).sum() / count
        zero = torch.zeros((), device=latents.device)
        return {"td": loss if used.any() else zero, "q_mean": (q.detach() * used).sum() / count}


class PaperHead(ValueHead):
    """``paper``: the literal reading, ``Q(τ^z_t, a_t)`` on the reconstruction pass's
    decoder latent of the state token (ablation; it sees the return tokens)."""

    name: ClassVar[str] = "paper"
    reads_reconstruction: ClassVar[bool] = True


class IQLHead(ValueHead):
    """``iql``: IQL-style twin Q and a V head on detached value-pass latents (no TD
    gradient reaches the transformer), as the released code: V by expectile regression
    on the target's ``min(Q̄)``, Q by MSE on ``r + γ V̄(next)``."""

    name: ClassVar[str] = "iql"
    needs_target_latents: ClassVar[bool] = True

    def __init__(self, width: int, act_dim: int, hidden: int):
        super().__init__(width, act_dim, hidden)
        self.q2 = _QNetwork(width, act_dim, hidden)
        self.v = nn.Sequential(nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def q(self, latent: Tensor, action: Tensor) -> Tensor:
        """The twin minimum, on detached latents."""
        latent = latent.detach()
        return torch.minimum(self.q1(latent, action), self.q2(latent, action))

    def state_value(self, latent: Tensor) -> Tensor:
        return self.v(latent.detach()).squeeze(-1)  # type: ignore[no-any-return]

    def successor_value(self, next_latents: Tensor, next_actions: Tensor) -> Tensor:
        return self.state_value(next_latents)

    def loss(
        self,
        target_head: ValueHead,
        latents: Tensor,
        actions: Tensor,
        target: Tensor,
        used: Tensor,
        count: Tensor,
        expectile: float,
        target_latents: Tensor | None,
    ) -> dict[str, Tensor]:
        assert target_latents is not None
        detached = latents.detach()
        with torch.no_grad():
            target_q = target_head.q(target_latents, actions).float()
        v = self.state_value(latents).float()
        v_loss = (expectile_loss(target_q - v, expectile) * used).sum() / count
        q1 = self.q1(detached, actions).float()
        q2 = self.q2(detached, actions).float()
        q_loss = (((target - q1).square() + (target - q2).square()) * used).sum() / count
        return {"td": v_loss + q_loss, "q_mean": (torch.minimum(q1, q2) * used).sum() / count}


# The value designs by name (TrainConfig.value_design), as the selection rules are.
VALUE_HEADS: dict[str, type[ValueHead]] = {h.name: h for h in (ValueHead, PaperHead, IQLHead)}


def register_value_head(head: type[ValueHead]) -> type[ValueHead]:
    """Register a value design under ``head.name`` (usable as a class decorator); the
    config, the CLI's ``--value-design`` and Doctor's network then know it."""
    if head.name in VALUE_HEADS and VALUE_HEADS[head.name] is not head:
        raise ValueError(f"value design {head.name!r} is registered already")
    VALUE_HEADS[head.name] = head
    return head


def value_head(design: str, width: int, act_dim: int, hidden: int) -> ValueHead:
    """The head of ``design``; a ValueError naming the registered designs."""
    if design not in VALUE_HEADS:
        raise ValueError(f"value_design must be one of {', '.join(VALUE_HEADS)}, got {design!r}")
    return VALUE_HEADS[design](width, act_dim, hidden)


def td_pairs(mask: Tensor, next_mask: Tensor, chain_ends: Tensor) -> tuple[Tensor, Tensor]:
    """Which positions get a TD target, as (bootstrapped, terminal) masks (B, K): the
    step n later exists (``next_mask``, the shifted window's validity) and no end lies
    on the way, or an end lies on the way (``chain_ends``: the sampler's
    ``ahead_episode_ends`` or ``ahead_terminations``)."""
    bootstrap = mask & next_mask & ~chain_ends
    terminal = mask & chain_ends
    return bootstrap, terminal


def td_targets(
    ahead_rewards: Tensor,
    successor: Tensor,
    bootstrap: Tensor,
    terminal: Tensor,
    discount: float,
    steps: int,
) -> Tensor:
    """The n-step targets (B, K): ``ahead_rewards + γ^n · successor`` where bootstrapped,
    ``ahead_rewards`` where the chain ends, 0 elsewhere (masked out by the caller)."""
    if steps < 1:
        raise ValueError(f"td_steps must be ≥ 1, got {steps}")
    bootstrapped = ahead_rewards + discount**steps * successor
    zero = torch.zeros_like(ahead_rewards)
    return torch.where(bootstrap, bootstrapped, torch.where(terminal, ahead_rewards, zero))


def td_loss(
    head: ValueHead,
    target_head: ValueHead,
    latents: Tensor,
    actions: Tensor,
    ahead_rewards: Tensor,
    bootstrap: Tensor,
    terminal: Tensor,
    discount: float,
    expectile: float,
    *,
    next_target_latents: Tensor,
    next_actions: Tensor,
    target_latents: Tensor | None = None,
    floor: Tensor | None = None,
    steps: int = 1,
) -> dict[str, Tensor]:
    """Eq. 5 over a batch of windows. ``latents`` (B, K, width) from the online model;
    ``ahead_rewards``, ``bootstrap``, ``terminal`` (B, K): each position's n-step reward
    sum and which positions get a target (:func:`td_pairs`); ``next_target_latents``
    from the EMA target (no gradient) over the window shifted by ``steps`` steps, whose
    actions are ``next_actions`` (B, K, act_dim); ``target_latents``: the target over the
    window itself (``iql`` only: its V regresses on the target's Q of the same step).
    ``floor`` (B, K), if given, lower-bounds every target (the data's return-to-go: a
    Monte-Carlo floor)."""
    used = bootstrap | terminal
    count = used.sum().clamp(min=1)
    with torch.no_grad():
        successor = target_head.successor_value(next_target_latents, next_actions)
        target = td_targets(
            ahead_rewards.float(), successor.float(), bootstrap, terminal, discount, steps
        )
        if floor is not None:
            target = torch.maximum(target, floor.float())
    return head.loss(target_head, latents, actions, target, used, count, expectile, target_latents)


def positions_with_target(
    episode_lengths: Any, terminated: Any, td_steps: int, value_end: str
) -> int:
    """How many steps of the data get a TD target: every one with ``value_end="episode"``;
    with ``"termination"``, those whose n-step chain stays inside its episode or meets a
    termination (a chain that meets a truncated end first has none)."""
    if value_end == "episode":
        return int(sum(int(n) for n in episode_lengths))
    return int(
        sum(
            int(length) if ended else max(0, int(length) - td_steps)
            for length, ended in zip(episode_lengths, terminated, strict=True)
        )
    )


def check_value_targets(config: Any, dataset: Any) -> None:
    """Refuse a config under which q gets no target on this data (it would train on
    nothing, silently): ``value_end="termination"`` with ``td_steps`` at least as long as
    every episode of data with no terminations (Maze2D, a truncated locomotion set)."""
    lengths = dataset.episode_lengths
    terminated = dataset.terminations[dataset.episode_starts[1:] - 1]
    td_steps, value_end = config.experimental.td_steps, config.experimental.value_end
    if positions_with_target(lengths, terminated, td_steps, value_end) == 0:
        raise ValueError(
            f"value_end 'termination' with td_steps {td_steps}: no step of this "
            f"data gets a TD target (no episode terminates, and none is longer than "
            f"{td_steps} steps), so q would learn nothing; use value_end 'episode' "
            f"or td_steps below {int(lengths.max())}"
        )
