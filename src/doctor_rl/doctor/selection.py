"""The double check's two registries: how one of N candidates is chosen (a *selection
rule*, ``DoubleCheckConfig.mode``) and how a candidate's return enters its window
(``DoubleCheckConfig.candidate_history``). This module registers what the paper and
the released code use: ``alignment`` (argmin |q − R|, Eq. 8), ``max`` (argmax q, the
released code), ``boltzmann`` (Eq. 9, fine-tuning's explorer) and ``current`` windows.
The experiments' controls are registered by :mod:`doctor_rl.experiments.controls`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from doctor_rl.data.return_token import ReturnToken


@dataclass(frozen=True)
class Choice:
    """What a selection rule sees, for the R environments computed this step: ``q``
    (R, N) in return units, the candidates' returns (R, N), the current targets (R,),
    each environment's own random stream, β, the run's return token and the rule's argument
    (the ``c`` of ``offset+c``; None for a rule without one)."""

    q: np.ndarray
    candidates: np.ndarray
    target: np.ndarray
    rngs: Sequence[np.random.Generator]
    beta: float
    token: ReturnToken
    argument: float | None


SelectionRule = Callable[[Choice], np.ndarray]  # → the chosen index per row, (R,) int64
CandidateWindows = Callable[..., torch.Tensor]  # see candidate_return_windows
_RULES: dict[str, tuple[SelectionRule, bool]] = {}  # name → (rule, takes an argument)
_WINDOWS: dict[str, CandidateWindows] = {}
_CONTROLS = "the experiments' controls (random, offset±c, shifted) register on import of "
_CONTROLS += "doctor_rl.experiments.controls"


def _known(registry: dict[str, Any], what: str) -> str:
    return f"one of the registered {what} {', '.join(registry)} ({_CONTROLS})"


def register_selection_rule(name: str, rule: SelectionRule, *, argument: bool = False) -> None:
    """Make ``rule`` available as ``DoubleCheckConfig(mode=name)``; with ``argument``
    the mode names a number too, ``name+1.5`` / ``name-3``."""
    if not re.fullmatch(r"[a-z_]+", name):
        raise ValueError(f"a selection rule's name is lower-case letters, got {name!r}")
    _RULES[name] = (rule, argument)


def register_candidate_windows(name: str, windows: CandidateWindows) -> None:
    """Make ``windows`` available as ``DoubleCheckConfig(candidate_history=name)``."""
    _WINDOWS[name] = windows


def candidate_windows(name: str) -> CandidateWindows:
    """The registered candidate windows ``name`` (``DoubleCheckConfig.candidate_history``)."""
    if name not in _WINDOWS:
        raise ValueError(
            f"DoubleCheckConfig.candidate_history must be {_known(_WINDOWS, 'windows')}, "
            f"got {name!r}"
        )
    return _WINDOWS[name]


def selection_rule(mode: str) -> tuple[SelectionRule, float | None]:
    """The registered rule a mode names, and its argument (``offset+13`` → 13.0)."""
    match = re.fullmatch(r"([a-z_]+)([+-].+)?", str(mode))
    name, text = (match.group(1), match.group(2)) if match else (str(mode), None)
    if name not in _RULES:
        raise ValueError(f"DoubleCheckConfig.mode must be {_known(_RULES, 'rules')}, got {mode!r}")
    rule, takes = _RULES[name]
    if not takes:
        if text is not None:
            raise ValueError(f"selection rule {name!r} takes no argument, got {mode!r}")
        return rule, None
    try:
        argument = float(text) if text is not None else math.nan
    except ValueError:
        argument = math.nan
    if not math.isfinite(argument):
        raise ValueError(
            f"selection rule {name!r} needs a finite number with it, as {name}+1.5, got {mode!r}"
        )
    return rule, argument


def _alignment(choice: Choice) -> np.ndarray:
    chosen: np.ndarray = np.abs(choice.q - choice.target[:, None]).argmin(axis=1)
    return chosen


def _max(choice: Choice) -> np.ndarray:
    chosen: np.ndarray = choice.q.argmax(axis=1)
    return chosen


def _boltzmann(choice: Choice) -> np.ndarray:
    scaled = choice.token.scaled(choice.q)
    return np.array(
        [
            boltzmann_choice(scaled[j : j + 1], choice.beta, rng)[0]
            for j, rng in enumerate(choice.rngs)
        ],
        dtype=np.int64,
    )


def current_windows(
    returns: torch.Tensor,
    candidates: np.ndarray,
    target: np.ndarray,
    p: int,
    token: ReturnToken,
    discount: float,
) -> torch.Tensor:
    """The history's return tokens with position ``p`` replaced by each candidate's."""
    n = candidates.shape[1]
    out = returns.repeat_interleave(n, dim=0)
    out[:, p] = torch.from_numpy(token.scaled(candidates.reshape(-1))).to(out)
    return out


def boltzmann_choice(values: np.ndarray, beta: float, rng: np.random.Generator) -> np.ndarray:
    """One index per row of ``values`` (E, N), drawn with probability
    ``exp(β v_i) / Σ_j exp(β v_j)`` (paper Eq. 9); β → ∞ is the argmax."""
    if beta < 0:
        raise ValueError(f"beta must be non-negative, got {beta}")
    logits = beta * np.asarray(values, dtype=np.float64)
    logits -= logits.max(axis=1, keepdims=True)  # exp of ≤ 0: no overflow at any β
    weights = np.exp(logits)
    cumulative = np.cumsum(weights / weights.sum(axis=1, keepdims=True), axis=1)
    draws = rng.random((values.shape[0], 1))
    chosen: np.ndarray = np.minimum((cumulative < draws).sum(axis=1), values.shape[1] - 1)
    return chosen


register_selection_rule("alignment", _alignment)
register_selection_rule("max", _max)
register_selection_rule("boltzmann", _boltzmann)
register_candidate_windows("current", current_windows)
