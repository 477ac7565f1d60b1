"""Return-alignment metrics (METHOD.md §8): numbers for what the paper shows as plots."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from doctor_rl.stats import spearman

__all__ = ["alignment_metrics", "spearman"]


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
