from __future__ import annotations

import pytest
import torch

from doctor_rl.value import ValueHead, expectile_loss, nstep_targets, td_loss, td_pairs


def test_expectile_loss_weights() -> None:
    diff = torch.tensor([-2.0, -1.0, 0.0, 1.0, 2.0])
    loss = expectile_loss(diff, 0.9)
    torch.testing.assert_close(loss, torch.tensor([0.4, 0.1, 0.0, 0.9, 3.6]))
    torch.testing.assert_close(expectile_loss(diff, 0.5), 0.5 * diff.square())


def test_td_pairs_respect_padding_and_terminals() -> None:
    mask = torch.tensor([[True, True, True, False], [True, True, True, True]])
    terminations = torch.tensor([[False, False, False, False], [False, True, False, False]])
    bootstrap, terminal = td_pairs(mask, terminations)
    assert bootstrap.tolist() == [[True, True, False, False], [True, False, True, False]]
    assert terminal.tolist() == [[False, False, False, False], [False, True, False, False]]


def _constant_head(value: float) -> ValueHead:
    head = ValueHead("causal", width=4, act_dim=2, hidden=8)
    with torch.no_grad():
        for parameter in head.parameters():
            parameter.zero_()
        head.q1.net[2].bias.fill_(value)  # q ≡ value everywhere
    return head


def test_episode_ends_anchor_q_and_the_floor_lifts_targets() -> None:
    """An episode end passed as a termination gets the reward alone as its target; the
    Monte-Carlo floor lifts every target to at least the return-to-go."""
    head, target = _constant_head(0.0), _constant_head(5.0)
    latents = torch.zeros(1, 3, 4)
    actions = torch.zeros(1, 3, 2)
    rewards = torch.tensor([[1.0, 1.0, 2.0]])
    mask = torch.ones(1, 3, dtype=torch.bool)
    no_end = torch.zeros(1, 3, dtype=torch.bool)
    end = torch.tensor([[False, False, True]])
    common = (head, target, latents, actions, rewards, mask)
    nothing_after = _after(latents, actions, False)
    # q ≡ 0, so the loss is ν · Σ target² / count over the steps that have a target.
    plain = td_loss(*common, no_end, discount=1.0, expectile=0.5, **nothing_after)
    torch.testing.assert_close(plain["td"], torch.tensor(0.5 * (6.0**2 + 6.0**2) / 2))
    anchored = td_loss(*common, end, discount=1.0, expectile=0.5, **nothing_after)
    torch.testing.assert_close(anchored["td"], torch.tensor(0.5 * (36 + 36 + 4) / 3))
    floor = torch.tensor([[10.0, 0.0, 3.0]])
    lifted = td_loss(*common, end, discount=1.0, expectile=0.5, floor=floor, **nothing_after)
    torch.testing.assert_close(lifted["td"], torch.tensor(0.5 * (100 + 36 + 9) / 3))


def _after(latents: torch.Tensor, actions: torch.Tensor, exists: bool) -> dict[str, torch.Tensor]:
    """The shifted window's arguments of ``td_loss``: the same latents and actions, with
    (``exists``) or without a step after the window."""
    return {
        "next_target_latents": latents,
        "next_actions": actions,
        "next_mask": torch.full((latents.shape[0],), exists),
    }


def test_a_window_that_ends_before_its_episode_trains_q_at_its_last_position() -> None:
    """The double check reads q at the window's last position: with the step after the
    window in the data, that position gets the bootstrap ``r + γ q̄(next)`` like the
    others (before 0.4 it had no target unless it ended the episode)."""
    head, target = _constant_head(0.0), _constant_head(5.0)
    latents = torch.zeros(1, 3, 4, requires_grad=True)
    actions = torch.zeros(1, 3, 2)
    rewards = torch.tensor([[1.0, 1.0, 2.0]])
    mask = torch.ones(1, 3, dtype=torch.bool)
    no_end = torch.zeros(1, 3, dtype=torch.bool)
    common = (head, target, latents, actions, rewards, mask, no_end)
    goes_on = td_loss(*common, discount=1.0, expectile=0.5, **_after(latents, actions, True))
    torch.testing.assert_close(goes_on["td"], torch.tensor(0.5 * (36 + 36 + 49) / 3))
    # the gradient reaches q's input at the last position
    head.q1.net[0].weight.data.normal_()
    head.q1.net[2].weight.data.fill_(1.0)
    head.q1.net[0].bias.data.fill_(1.0)
    (grad,) = torch.autograd.grad(
        td_loss(*common, discount=1.0, expectile=0.5, **_after(latents, actions, True))["td"],
        latents,
    )
    assert grad[0, -1].abs().sum() > 0
    (grad,) = torch.autograd.grad(
        td_loss(*common, discount=1.0, expectile=0.5, **_after(latents, actions, False))["td"],
        latents,
        allow_unused=True,
    )
    assert grad is None or grad[0, -1].abs().sum() == 0


def test_the_bootstrap_of_position_j_is_the_shifted_windows_position_j() -> None:
    """Target ``r_j + γ q̄(z'_j, a_{j+1})`` with ``z'`` the target's latents over the window
    shifted by one step and ``a_{j+1}`` its actions; q̄ here reads the action's first
    coordinate, so each position's bootstrap is told apart."""
    head, target = _constant_head(0.0), _constant_head(0.0)
    with torch.no_grad():
        target.q1.net[0].weight[0, 4] = 1.0  # hidden 0 = relu(a[0])
        target.q1.net[2].weight[0, 0] = 1.0
    latents = torch.zeros(1, 3, 4)
    actions = torch.zeros(1, 3, 2)
    next_actions = torch.tensor([[[2.0, 0.0], [3.0, 0.0], [4.0, 0.0]]])
    rewards = torch.tensor([[1.0, 1.0, 1.0]])
    mask = torch.ones(1, 3, dtype=torch.bool)
    no_end = torch.zeros(1, 3, dtype=torch.bool)
    loss = td_loss(
        head,
        target,
        latents,
        actions,
        rewards,
        mask,
        no_end,
        discount=0.5,
        expectile=0.5,
        next_target_latents=latents,
        next_actions=next_actions,
        next_mask=torch.tensor([True]),
    )
    targets = torch.tensor([1 + 0.5 * 2, 1 + 0.5 * 3, 1 + 0.5 * 4])
    torch.testing.assert_close(loss["td"], 0.5 * targets.square().mean())


def test_nstep_targets_by_hand() -> None:
    """n-step targets inside a window, against hand-computed values: a full chain, a
    terminal inside the chain, and a chain cut by the window's end (bootstraps from the
    last valid step's value); n = 1 is Eq. 5."""
    rewards = torch.tensor([[1.0, 2.0, 3.0, 4.0], [1.0, 2.0, 3.0, 4.0]])
    value = torch.tensor([[10.0, 20.0, 30.0, 40.0], [10.0, 20.0, 30.0, 40.0]])
    mask = torch.tensor([[True, True, True, True], [True, True, True, False]])
    terminations = torch.tensor([[False, False, False, False], [False, True, False, False]])
    bootstrap, terminal = td_pairs(mask, terminations)
    g = 0.5
    one = nstep_targets(rewards, value, bootstrap, terminal, g, 1)
    torch.testing.assert_close(one[0, :3], torch.tensor([1 + g * 20, 2 + g * 30, 3 + g * 40]))
    torch.testing.assert_close(one[1, :2], torch.tensor([1 + g * 20, 2.0]))
    three = nstep_targets(rewards, value, bootstrap, terminal, g, 3)
    # row 0: t=0 full 3 steps; t=1 two rewards then the window ends at 3 (value 40);
    # t=2 one step to 3, whose successor is outside: 3 + g·40.
    expected = [1 + g * 2 + g * g * 3 + g**3 * 40, 2 + g * 3 + g * g * 40, 3 + g * 40]
    torch.testing.assert_close(three[0, :3], torch.tensor(expected))
    # row 1: step 1 is terminal, so from t=0 the chain stops there with no bootstrap.
    torch.testing.assert_close(three[1, :2], torch.tensor([1 + g * 2, 2.0]))


def test_td_loss_with_one_step_matches_eq5_and_more_steps_carry_rewards_further() -> None:
    head, target = _constant_head(0.0), _constant_head(5.0)
    latents = torch.zeros(1, 4, 4)
    actions = torch.zeros(1, 4, 2)
    rewards = torch.tensor([[1.0, 1.0, 1.0, 1.0]])
    mask = torch.ones(1, 4, dtype=torch.bool)
    no_end = torch.zeros(1, 4, dtype=torch.bool)
    common = (head, target, latents, actions, rewards, mask, no_end)
    after = _after(latents, actions, False)
    one = td_loss(*common, discount=1.0, expectile=0.5, steps=1, **after)
    torch.testing.assert_close(one["td"], torch.tensor(0.5 * 3 * 36.0 / 3))
    # n = 3 from t=0: 1 + 1 + 1 + 5; t=1: 1 + 1 + 5 (cut at 3); t=2: 1 + 5.
    three = td_loss(*common, discount=1.0, expectile=0.5, steps=3, **after)
    torch.testing.assert_close(three["td"], torch.tensor(0.5 * (64 + 49 + 36) / 3))


def _random_windows(
    seed: int, batch: int, context: int, value_scale: float, termination_rate: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Random rewards and values on windows of random valid length with random
    terminations: (rewards, value, bootstrap, terminal)."""
    generator = torch.Generator().manual_seed(seed)
    rewards = torch.randn(batch, context, generator=generator)
    value = value_scale * torch.randn(batch, context, generator=generator)
    lengths = torch.randint(1, context + 1, (batch,), generator=generator)
    mask = torch.arange(context)[None] < lengths[:, None]
    terminations = (torch.rand(batch, context, generator=generator) < termination_rate) & mask
    bootstrap, terminal = td_pairs(mask, terminations)
    return rewards, value, bootstrap, terminal


def test_one_step_targets_equal_eq5_on_random_windows() -> None:
    """n = 1 is exactly ``r_t + γ q̄_{t+1}`` (and ``r_t`` at terminals), bit for bit, on
    random windows with padding and terminations."""
    rewards, value, bootstrap, terminal = _random_windows(0, 64, 10, 100.0, 0.1)
    successor = torch.zeros_like(rewards)
    successor[:, :-1] = value[:, 1:]
    eq5 = rewards + 0.99 * successor * bootstrap
    used = bootstrap | terminal
    assert used.any() and terminal.any()
    new = nstep_targets(rewards, value, bootstrap, terminal, 0.99, 1)
    assert torch.equal(new[used], eq5[used])


def _nstep_reference(rewards, value, bootstrap, terminal, discount, steps):
    """The docstring of ``nstep_targets``, one (window, position) at a time."""
    batch, context = rewards.shape
    out = torch.zeros(batch, context, dtype=torch.float64)
    for b in range(batch):
        for t in range(context):
            if not (bootstrap[b, t] or terminal[b, t]):
                continue
            total, scale = 0.0, 1.0
            for m in range(steps):
                j = t + m
                if not (bootstrap[b, j] or terminal[b, j]):  # the window ends at j
                    total += scale * float(value[b, j])
                    break
                total += scale * float(rewards[b, j])
                if terminal[b, j]:
                    break
                if m == steps - 1 or j + 1 >= context:
                    total += scale * discount * float(value[b, j + 1])
                    break
                scale *= discount
            out[b, t] = total
    return out


def test_nstep_targets_match_a_per_position_reference_on_random_windows() -> None:
    rewards, value, bootstrap, terminal = _random_windows(1, 16, 6, 10.0, 0.15)
    used = bootstrap | terminal
    for steps in (1, 2, 3, 6, 9):
        fast = nstep_targets(rewards, value, bootstrap, terminal, 0.9, steps)
        slow = _nstep_reference(rewards, value, bootstrap, terminal, 0.9, steps)
        torch.testing.assert_close(fast[used].double(), slow[used], rtol=1e-5, atol=1e-4)


def test_nstep_targets_bootstrap_past_the_window_on_random_windows() -> None:
    """With the step after the window (value of K + 1 columns, ``next_mask``), the last
    position bootstraps from column K, for every n, as the per-position reference does."""
    generator = torch.Generator().manual_seed(3)
    batch, context = 32, 5
    rewards = torch.randn(batch, context, generator=generator)
    value = 10.0 * torch.randn(batch, context + 1, generator=generator)
    mask = torch.ones(batch, context, dtype=torch.bool)
    terminations = torch.rand(batch, context, generator=generator) < 0.1
    next_mask = torch.rand(batch, generator=generator) < 0.7
    bootstrap, terminal = td_pairs(mask, terminations, next_mask)
    assert bool(bootstrap[:, -1].any())
    used = bootstrap | terminal
    for steps in (1, 2, 5, 7):
        fast = nstep_targets(rewards, value, bootstrap, terminal, 0.9, steps)
        slow = _nstep_reference(rewards, value, bootstrap, terminal, 0.9, steps)
        torch.testing.assert_close(fast[used].double(), slow[used], rtol=1e-5, atol=1e-4)
    with pytest.raises(ValueError, match="K \\+ 1"):
        nstep_targets(rewards, value[:, :context], bootstrap, terminal, 0.9, 1)
