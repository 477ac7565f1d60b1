from __future__ import annotations

from pathlib import Path

import pytest
import torch

from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.doctor.value import ValueHead, expectile_loss, td_loss, td_pairs, td_targets


def test_expectile_loss_weights() -> None:
    diff = torch.tensor([-2.0, -1.0, 0.0, 1.0, 2.0])
    loss = expectile_loss(diff, 0.9)
    torch.testing.assert_close(loss, torch.tensor([0.4, 0.1, 0.0, 0.9, 3.6]))
    torch.testing.assert_close(expectile_loss(diff, 0.5), 0.5 * diff.square())


def test_td_pairs_respect_padding_ends_and_the_shifted_window() -> None:
    """A position is bootstrapped when the step n later exists and no end lies on the
    way, terminal when an end lies on the way, and has no target otherwise (padding, or
    a chain that leaves the data without an end: a truncation under "termination")."""
    mask = torch.tensor([[True, True, True, False], [True, True, True, True]])
    next_mask = torch.tensor([[True, True, False, False], [True, False, False, False]])
    chain_ends = torch.tensor([[False, False, False, False], [False, True, True, False]])
    bootstrap, terminal = td_pairs(mask, next_mask, chain_ends)
    assert bootstrap.tolist() == [[True, True, False, False], [True, False, False, False]]
    assert terminal.tolist() == [[False, False, False, False], [False, True, True, False]]


def _constant_head(value: float) -> ValueHead:
    head = ValueHead(width=4, act_dim=2, hidden=8)
    with torch.no_grad():
        for parameter in head.parameters():
            parameter.zero_()
        head.q1.net[2].bias.fill_(value)  # q ≡ value everywhere
    return head


def _td(
    head: ValueHead,
    target: ValueHead,
    latents: torch.Tensor,
    actions: torch.Tensor,
    ahead: torch.Tensor,
    *,
    goes_on: torch.Tensor,
    ends: torch.Tensor,
    next_actions: torch.Tensor | None = None,
    **kwargs: object,
) -> dict[str, torch.Tensor]:
    """``td_loss`` on one fully valid window: ``goes_on`` marks the positions whose step
    n later exists, ``ends`` those whose chain meets an end; the shifted window's latents
    are the window's own."""
    mask = torch.ones_like(goes_on)
    bootstrap, terminal = td_pairs(mask, goes_on, ends)
    return td_loss(
        head,
        target,
        latents,
        actions,
        ahead,
        bootstrap,
        terminal,
        next_target_latents=latents,
        next_actions=actions if next_actions is None else next_actions,
        **kwargs,  # type: ignore[arg-type]
    )


def test_episode_ends_anchor_q_and_the_floor_lifts_targets() -> None:
    """A chain that meets an episode end gets its reward sum alone as its target; the
    Monte-Carlo floor lifts every target to at least the return-to-go."""
    head, target = _constant_head(0.0), _constant_head(5.0)
    latents = torch.zeros(1, 3, 4)
    actions = torch.zeros(1, 3, 2)
    rewards = torch.tensor([[1.0, 1.0, 2.0]])
    goes_on = torch.tensor([[True, True, False]])
    no_end = torch.zeros(1, 3, dtype=torch.bool)
    end = torch.tensor([[False, False, True]])
    common = (head, target, latents, actions, rewards)
    # q ≡ 0, so the loss is ν · Σ target² / count over the steps that have a target.
    plain = _td(*common, goes_on=goes_on, ends=no_end, discount=1.0, expectile=0.5)
    torch.testing.assert_close(plain["td"], torch.tensor(0.5 * (6.0**2 + 6.0**2) / 2))
    anchored = _td(*common, goes_on=goes_on, ends=end, discount=1.0, expectile=0.5)
    torch.testing.assert_close(anchored["td"], torch.tensor(0.5 * (36 + 36 + 4) / 3))
    floor = torch.tensor([[10.0, 0.0, 3.0]])
    lifted = _td(*common, goes_on=goes_on, ends=end, discount=1.0, expectile=0.5, floor=floor)
    torch.testing.assert_close(lifted["td"], torch.tensor(0.5 * (100 + 36 + 9) / 3))


def test_a_window_that_ends_before_its_episode_trains_q_at_its_last_position() -> None:
    """The double check reads q at the window's last position: with the step after the
    window in the data, that position gets the bootstrap ``r + γ q̄(next)`` like the
    others (before 0.4 it had no target unless it ended the episode)."""
    head, target = _constant_head(0.0), _constant_head(5.0)
    latents = torch.zeros(1, 3, 4, requires_grad=True)
    actions = torch.zeros(1, 3, 2)
    rewards = torch.tensor([[1.0, 1.0, 2.0]])
    no_end = torch.zeros(1, 3, dtype=torch.bool)
    everywhere = torch.ones(1, 3, dtype=torch.bool)
    not_last = torch.tensor([[True, True, False]])
    common = (head, target, latents, actions, rewards)
    kwargs = {"ends": no_end, "discount": 1.0, "expectile": 0.5}
    goes_on = _td(*common, goes_on=everywhere, **kwargs)
    torch.testing.assert_close(goes_on["td"], torch.tensor(0.5 * (36 + 36 + 49) / 3))
    # the gradient reaches q's input at the last position
    head.q1.net[0].weight.data.normal_()
    head.q1.net[2].weight.data.fill_(1.0)
    head.q1.net[0].bias.data.fill_(1.0)
    (grad,) = torch.autograd.grad(_td(*common, goes_on=everywhere, **kwargs)["td"], latents)
    assert grad[0, -1].abs().sum() > 0
    (grad,) = torch.autograd.grad(
        _td(*common, goes_on=not_last, **kwargs)["td"], latents, allow_unused=True
    )
    assert grad is None or grad[0, -1].abs().sum() == 0


def test_the_bootstrap_of_position_j_is_the_shifted_windows_position_j() -> None:
    """Target ``R_j + γⁿ q̄(z'_j, a_{j+n})`` with ``z'`` the target's latents over the
    window shifted by n steps, ``a_{j+n}`` its actions and ``R_j`` the n-step reward sum;
    q̄ here reads the action's first coordinate, so each position's bootstrap is told
    apart."""
    head, target = _constant_head(0.0), _constant_head(0.0)
    with torch.no_grad():
        target.q1.net[0].weight[0, 4] = 1.0  # hidden 0 = relu(a[0])
        target.q1.net[2].weight[0, 0] = 1.0
    latents = torch.zeros(1, 3, 4)
    actions = torch.zeros(1, 3, 2)
    next_actions = torch.tensor([[[2.0, 0.0], [3.0, 0.0], [4.0, 0.0]]])
    ahead = torch.tensor([[1.0, 1.5, 2.5]])
    everywhere = torch.ones(1, 3, dtype=torch.bool)
    no_end = torch.zeros(1, 3, dtype=torch.bool)
    for steps in (1, 3):
        loss = _td(
            head,
            target,
            latents,
            actions,
            ahead,
            goes_on=everywhere,
            ends=no_end,
            next_actions=next_actions,
            discount=0.5,
            expectile=0.5,
            steps=steps,
        )
        targets = ahead[0] + 0.5**steps * torch.tensor([2.0, 3.0, 4.0])
        torch.testing.assert_close(loss["td"], 0.5 * targets.square().mean())


def test_td_targets_by_hand_and_one_step_is_eq5_bit_for_bit() -> None:
    """Bootstrapped: ``R + γⁿ q̄``; chain ended: ``R``; no target: 0. With n = 1 and the
    reward as R, exactly ``r_t + γ q̄_{t+1}`` on random windows."""
    ahead = torch.tensor([[1.0, 2.0, 3.0]])
    successor = torch.tensor([[10.0, 20.0, 30.0]])
    bootstrap = torch.tensor([[True, False, False]])
    terminal = torch.tensor([[False, True, False]])
    three = td_targets(ahead, successor, bootstrap, terminal, 0.5, 3)
    torch.testing.assert_close(three, torch.tensor([[1 + 0.125 * 10, 2.0, 0.0]]))
    generator = torch.Generator().manual_seed(0)
    rewards = torch.randn(64, 10, generator=generator)
    value = 100 * torch.randn(64, 10, generator=generator)
    bootstrap = torch.rand(64, 10, generator=generator) < 0.8
    terminal = ~bootstrap & (torch.rand(64, 10, generator=generator) < 0.5)
    new = td_targets(rewards, value, bootstrap, terminal, 0.99, 1)
    eq5 = torch.where(bootstrap, rewards + 0.99 * value, rewards)
    used = bootstrap | terminal
    assert torch.equal(new[used], eq5[used]) and (new[~used] == 0).all()
    with pytest.raises(ValueError, match="td_steps"):
        td_targets(rewards, value, bootstrap, terminal, 0.99, 0)


def test_a_value_end_that_leaves_q_without_a_target_is_refused(tiny_maze: EpisodeDataset) -> None:
    """Maze2D never terminates: with value_end 'termination' and td_steps past every
    episode no step had a target and q silently learnt nothing (issue 40)."""
    from doctor_rl.doctor.value import positions_with_target
    from doctor_rl.methods import preset
    from doctor_rl.train import Trainer

    assert positions_with_target([5, 3], [False, True], 4, "termination") == 1 + 3
    assert positions_with_target([5, 3], [False, False], 9, "episode") == 8
    longest = int(tiny_maze.episode_lengths.max())
    config = preset("tiny", value_end="termination", td_steps=longest)
    with pytest.raises(ValueError, match="no step of this data gets a TD target"):
        Trainer(config, "unused", dataset=tiny_maze, progress=False)
    Trainer(
        preset("tiny", value_end="termination", td_steps=longest - 1),
        "unused",
        dataset=tiny_maze,
        progress=False,
    )


def test_a_value_design_is_a_registered_head_class(tmp_path: Path) -> None:
    """Issue 41 item 3: value designs are head classes in a registry, as the selection
    rules are; a new one registers and trains through the config, and an unknown name is
    refused with the registered ones."""
    from doctor_rl.data.maze2d import build_maze2d
    from doctor_rl.doctor.value import VALUE_HEADS, ValueHead, register_value_head, value_head
    from doctor_rl.methods import preset
    from doctor_rl.train import Trainer

    assert list(VALUE_HEADS) == ["causal", "paper", "iql"]
    with pytest.raises(ValueError, match=r"value_design must be one of causal, paper, iql"):
        value_head("twin", 4, 2, 8)

    class HalfHead(ValueHead):
        name = "half"

        def q(self, latent: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
            return 0.5 * self.q1(latent, action)  # type: ignore[no-any-return]

    register_value_head(HalfHead)
    try:
        data = build_maze2d("maze2d-umaze", steps=400, seed=0, progress=False)
        config = preset("tiny", method="doctor", steps=2, value_design="half")
        trainer = Trainer(config, tmp_path / "half", dataset=data, progress=False)
        trainer.train()
        assert isinstance(trainer.model.value_head, HalfHead)
    finally:
        del VALUE_HEADS["half"]
