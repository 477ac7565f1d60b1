"""The double check's controls, used by experiments only (E2 and the diagnostics of
docs/alignment.md), registered with the core's selection and window registries on
import:

- ``mode="random"``: the same N candidates, one drawn uniformly, q ignored: what the
  candidates alone do, the bar the double check's choice must beat;
- ``mode="offset+c"``: the candidate asked for closest to ``R_t + c``, q ignored: the
  control for a constant bias (does q's choice know more than "ask for a bit more"?);
- ``candidate_history="shifted"``: a candidate's return moves the past return tokens
  of its window too, by ``γ^(p−j) (R_i − R_t)`` at position j, so every window is a
  consistent return-to-go sequence, as in the training data.
"""

from __future__ import annotations

import numpy as np
import torch

from doctor_rl.data.return_token import ReturnToken
from doctor_rl.doctor.selection import (
    Choice,
    register_candidate_windows,
    register_selection_rule,
)


def random_choice(choice: Choice) -> np.ndarray:
    """One candidate per row, uniformly, from that environment's own stream."""
    n = choice.q.shape[1]
    return np.array([rng.integers(n) for rng in choice.rngs], dtype=np.int64)


def offset_choice(choice: Choice) -> np.ndarray:
    """The candidate whose return is closest to ``R_t + c`` (``c``: the argument)."""
    assert choice.argument is not None
    wanted = choice.target[:, None] + choice.argument
    chosen: np.ndarray = np.abs(choice.candidates - wanted).argmin(axis=1)
    return chosen


def shifted_windows(
    returns: torch.Tensor,
    candidates: np.ndarray,
    target: np.ndarray,
    p: int,
    token: ReturnToken,
    discount: float,
) -> torch.Tensor:
    """Positions j ≤ p move by ``γ^(p−j) (R_i − R_t)`` (R_j = r_j + γ R_(j+1)); at j = p
    that is the candidate's return itself."""
    n = candidates.shape[1]
    out = returns.repeat_interleave(n, dim=0)
    offset = (candidates - np.asarray(target, dtype=np.float64)[:, None]).reshape(-1)
    powers = discount ** np.arange(p, -1, -1, dtype=np.float64)  # γ^(p−j), j = 0 … p
    shift = token.scaled(offset[:, None] * powers[None, :])
    out[:, : p + 1] += torch.from_numpy(shift).to(out)
    return out


def selection_mode(mode: str, offset: float = 0.0) -> str:
    """The ``DoubleCheckConfig.mode`` for a CLI's ``--mode`` and ``--offset``: the
    offset control at ``c`` is ``offset+c`` (as result files name it); an offset is
    refused with any other mode."""
    if mode == "offset":
        return f"offset{offset:+g}"
    if offset != 0:
        raise ValueError(f"--offset is only used by --mode offset, not {mode!r}")
    return mode


register_selection_rule("random", random_choice)
register_selection_rule("offset", offset_choice, argument=True)
register_candidate_windows("shifted", shifted_windows)
