"""Do the batches just before a checkpoint predict its score? The run's streams replayed.

    python -m benchmarks.diagnostics.batch_stream CELL.json [CELL.json …] \\
        [--windows 50,200,1000] [--out docs/results/diagnostics/batch_stream/x.json]

Every E1 cell trains from two streams fixed by its seed: the windows (``WindowSampler``)
and, for the masked models, one mask per batch (MTM's AUTO_MASK). Seed-0 runs of every
method and variant draw the same windows, and every masked seed-0 run draws the same
mask positions, so a checkpoint that fails under all of them points at what those steps
drew. This script replays both streams with a fresh ``Trainer`` built from the cell's
config and dataset (``Trainer.draw``, the call every training step makes first; nothing
is trained) and measures, per step:

- ``pre_fall``: the share of the batch's windows that end within 50 steps of their
  episode's end (hopper's episodes nearly all end in a fall);
- ``window_step``: the mean step in the episode of the windows' last step;
- ``acting_state``: whether the mask shows the state at the window's last position (the
  one acting reads); ``visible``: how many tokens the mask shows; ``inference_view``:
  whether the mask is exactly the view used when acting.

For each checkpoint, each measure is averaged over the ``--windows`` steps before it,
and the rank correlation (Spearman) with the checkpoint's normalised score is reported,
per cell. A measure that moves the masked models' score should correlate in their cells
and not in DT's.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.paths import command_line
from doctor_rl.config import TrainConfig
from doctor_rl.core.files import write_json
from doctor_rl.core.provenance import code_version
from doctor_rl.core.stats import spearman
from doctor_rl.data.loaders import load as load_dataset
from doctor_rl.doctor.model import STATE, inference_view, token_index
from doctor_rl.train import Trainer

PRE_FALL_STEPS = 50
MEASURES = ("pre_fall", "window_step", "acting_state", "visible", "inference_view")


def replay(trainer: Trainer, steps: int) -> dict[str, np.ndarray]:
    """The measures of the first ``steps`` batches ``trainer`` draws, one row per step."""
    data, context = trainer.dataset, trainer.context
    lengths = data.episode_lengths
    acting = token_index(context - 1, STATE)  # the state token at the last position
    view = inference_view(context, context - 1)
    rows = {name: np.zeros(steps) for name in MEASURES}
    for step in range(steps):
        windows, mask = trainer.draw()
        last = windows["mask"].sum(axis=1) - 1  # the last valid position of each window
        rows_idx = np.arange(last.size)
        at_end = windows["timesteps"][rows_idx, last]
        left = lengths[windows["episode_index"]] - 1 - at_end
        rows["pre_fall"][step] = float(np.mean(left < PRE_FALL_STEPS))
        rows["window_step"][step] = float(np.mean(at_end))
        if mask is None:  # a method without masks (DT): it always sees its whole window
            for name in ("acting_state", "visible", "inference_view"):
                rows[name][step] = np.nan
            continue
        rows["acting_state"][step] = float(acting in mask)
        rows["visible"][step] = float(mask.size)
        rows["inference_view"][step] = float(np.array_equal(mask, view))
    return rows


def cell_stream(path: Path, windows: list[int]) -> dict[str, Any]:
    cell = json.loads(path.read_text())
    config = TrainConfig.from_dict(cell["config"], where=f"{path}: config")
    spec = config.dataset or config.task
    data = load_dataset(spec, task=config.task)
    recorded = cell["dataset"]["content_hash"]
    if data.content_hash() != recorded:
        raise SystemExit(
            f"{path}: dataset.content_hash is {recorded}, but {spec} here hashes to "
            f"{data.content_hash()}: rebuild the dataset the cell was trained on"
        )
    checkpoints = [c for c in cell["checkpoints"] if c["step"] >= max(windows)]
    if len(checkpoints) < 3:
        raise SystemExit(
            f"{path}: {len(checkpoints)} checkpoints at or after step {max(windows)}; "
            "need 3 to rank (lower --windows)"
        )
    with tempfile.TemporaryDirectory() as scratch:  # the trainer writes nothing until train()
        trainer = Trainer(config, scratch, dataset=data, progress=False)
        rows = replay(trainer, max(c["step"] for c in checkpoints))
    scores = [c["normalized_mean"] for c in checkpoints]
    result: dict[str, Any] = {
        "cell": str(path),
        "task": config.task,
        "method": config.method,
        "seed": config.seed,
        "dataset": cell["dataset"],
        "steps": [c["step"] for c in checkpoints],
        "scores": scores,
        "spearman": {},
        "before_checkpoint": {},
    }
    for width in windows:
        means = {
            name: [float(values[c["step"] - width : c["step"]].mean()) for c in checkpoints]
            for name, values in rows.items()
        }
        result["before_checkpoint"][str(width)] = means
        # A measure that never changes (e.g. no inference view in the window) has no rank:
        # None, not NaN, so the file stays JSON.
        rho = {name: spearman(means[name], scores) for name in MEASURES}
        result["spearman"][str(width)] = {k: None if np.isnan(v) else v for k, v in rho.items()}
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cells", nargs="+")
    parser.add_argument("--windows", default="50,200,1000", help="steps before a checkpoint")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    try:
        windows = sorted({int(w) for w in args.windows.split(",")})
    except ValueError:
        raise SystemExit(f"--windows: comma-separated step counts, got {args.windows!r}") from None
    if windows[0] < 1:
        raise SystemExit(f"--windows: each at least 1, got {args.windows!r}")
    started = time.perf_counter()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    results = []
    for path in args.cells:
        result = cell_stream(Path(path), windows)
        results.append(result)
        for width, rho in result["spearman"].items():
            line = " ".join(
                f"{name} {'–' if value is None else f'{value:+.2f}'}" for name, value in rho.items()
            )
            print(f"{Path(path).stem} last {width} steps: {line}", flush=True)
    write_json(
        Path(args.out),
        {
            "command": command_line(),
            "pre_fall_steps": PRE_FALL_STEPS,
            "windows": windows,
            "datasets": {
                r["task"]: {"content_hash": r["dataset"]["content_hash"]} for r in results
            },
            "seeds": sorted({r["seed"] for r in results}),
            "cells": results,
            "code_version": code_version(),
            "wall_s": round(time.perf_counter() - started, 1),
        },
    )


if __name__ == "__main__":
    main()
