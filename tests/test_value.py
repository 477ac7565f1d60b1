from __future__ import annotations

import torch

from doctor_rl.value import expectile_loss, td_pairs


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
