"""Return-alignment metrics (METHOD.md §8): numbers for what the paper shows as plots."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike


def _ranks(values: np.ndarray) -> np.ndarray:
    """Ranks 1..n, ties sharing their average rank."""
    order = np.argsort(values, kind="stable")
    ranks = np.empty(len(values), dtype=np.float64)
    ranks[order] = np.arange(1, len(values) + 1)
    for value in np.unique(values):
        tied = values == value
        ranks[tied] = ranks[tied].mean()
    return ranks


def spearman(x: ArrayLike, y: ArrayLike) -> float:
    """Spearman's rank correlation (NaN when either side is constant)."""
    rx, ry = _ranks(np.asarray(x, dtype=np.float64)), _ranks(np.asarray(y, dtype=np.float64))
    if rx.std() == 0 or ry.std() == 0:
        return float("nan")
    return float(np.corrcoef(rx, ry)[0, 1])


def alignment_metrics(
    targets: ArrayLike, achieved: ArrayLike, data_min: float, data_max: float
) -> dict[str, Any]:
    """Alignment of mean achieved returns to their targets.

    ``error_inside`` / ``error_beyond``: mean |achieved − target| over the targets
    inside the dataset's support (≤ its max return) / beyond it, divided by the
    dataset's return range; ``spearman``: rank correlation of target vs achieved;
    ``best``: the best mean achieved return.
    """
    t = np.asarray(targets, dtype=np.float64)
    a = np.asarray(achieved, dtype=np.float64)
    span = max(data_max - data_min, 1e-9)
    error = np.abs(a - t) / span
    inside = t <= data_max
    return {
        "error_inside": float(error[inside].mean()) if inside.any() else float("nan"),
        "error_beyond": float(error[~inside].mean()) if (~inside).any() else float("nan"),
        "error_all": float(error.mean()),
        "spearman": spearman(t, a),
        "best": float(a.max()),
        "targets_inside": int(inside.sum()),
        "targets_beyond": int((~inside).sum()),
    }
