"""Return-alignment metrics (METHOD.md §8): numbers for what the paper shows as plots."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from doctor_rl.core.stats import spearman

__all__ = [
    "BAND_FACTORS",
    "PERCENTILES",
    "alignment_metrics",
    "literature_grid",
    "literature_metrics",
    "spearman",
]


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


# The grid the return-alignment literature reports (RADT, TMLR 2025): 7 targets evenly
# spaced from the 5th to the 95th percentile of the data's episode returns; and a band
# beyond the data at 1.0–3.0 × its best return (paper Fig. 5).
PERCENTILES = np.linspace(5.0, 95.0, 7)
BAND_FACTORS = (1.0, 1.5, 2.0, 2.5, 3.0)


def literature_grid(episode_returns: ArrayLike) -> tuple[list[float], list[str]]:
    """(targets, kinds): the 7 percentile targets ("percentile") and the band ("band")."""
    returns = np.asarray(episode_returns, dtype=np.float64)
    inside = np.percentile(returns, PERCENTILES).tolist()
    band = [factor * float(returns.max()) for factor in BAND_FACTORS]
    return inside + band, ["percentile"] * len(inside) + ["band"] * len(band)


def literature_metrics(
    kinds: Sequence[str],
    targets: ArrayLike,
    achieved_by_seed: ArrayLike,
    reference_min: float,
    reference_max: float,
) -> dict[str, Any]:
    """RADT's alignment error: |mean achieved − target| × 100 / (reference max − min),
    per seed and target, averaged over the percentile targets (``radt_error``) or the
    band (``band_error``) and over seeds; ``*_by_seed``: the per-seed averages (their std
    is the seeds' spread)."""
    t = np.asarray(targets, dtype=np.float64)
    a = np.atleast_2d(np.asarray(achieved_by_seed, dtype=np.float64))  # (seeds, targets)
    if a.shape[1] != len(t) or len(kinds) != len(t):
        raise ValueError(
            f"targets ({len(t)}), kinds ({len(kinds)}) and achieved ({a.shape[1]} per seed) "
            "must have one entry per target"
        )
    error = np.abs(a - t) * 100.0 / (reference_max - reference_min)
    out: dict[str, Any] = {}
    for kind, name in (("percentile", "radt_error"), ("band", "band_error")):
        chosen = np.asarray([k == kind for k in kinds])
        by_seed = error[:, chosen].mean(axis=1) if chosen.any() else np.full(len(a), np.nan)
        out[name] = float(by_seed.mean())
        out[f"{name}_by_seed"] = by_seed.tolist()
        out[f"{name}_seed_std"] = float(by_seed.std())
    return out
