"""The fine-tuning run's two CSV logs: ``episodes.csv`` (one row per online episode)
and ``evaluations.csv`` (one row per evaluation)."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

EPISODE_FIELDS = (
    "episode",
    "env_steps",
    "return",
    "length",
    "target",
    "updates",
    "loss",
    "td",
    "q_mean",
    "explore_q",
    "rollout_s",
    "update_s",
    "wall_s",
)
EVAL_FIELDS = (
    "env_steps",
    "episodes",
    "updates",
    "target",
    "return_mean",
    "return_std",
    "normalized_mean",
    "normalized_std",
    "wall_s",
)


def append_row(path: Path, fields: tuple[str, ...], row: dict[str, Any]) -> None:
    new = not path.exists() or path.stat().st_size == 0
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(fields))
        if new:
            writer.writeheader()
        writer.writerow(row)


def read_csv(path: Path) -> list[dict[str, Any]]:
    """A log's rows with numbers as numbers."""
    if not path.exists():
        return []
    with path.open() as f:
        rows = list(csv.DictReader(f))
    parsed = []
    for row in rows:
        parsed.append({k: _number(v) for k, v in row.items()})
    return parsed


def _number(text: str) -> Any:
    try:
        value = float(text)
    except ValueError:
        return text
    return int(value) if value.is_integer() and "." not in text else value
