"""The value check of one model in one file (issue 38 items 2–4): q at the acting
position (from ``value_check``) and the candidates' spread and ranking (from
``candidates``), with both commands, so that anyone can re-check it.

    python -m benchmarks.diagnostics.value_check_summary CELL.json CANDIDATES.json
        [--setting 0.5,current,1.5] [--grid GRID.json]
        [--out docs/results/diagnostics/value_check/value_check.json]

``--setting`` (δ fraction, window kind, target factor) picks the setting of
CANDIDATES.json (a ``candidates`` run with many states) that the spread and ranking keys
report: the double check's default. ``--grid``: a ``candidates`` run over many settings,
whose summaries are kept under ``candidate_settings``. Every input must be the same
run's (its training split's hash).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from benchmarks.paths import command_line
from doctor_rl.core.files import write_json
from doctor_rl.core.provenance import code_version


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cell", type=Path)
    parser.add_argument("candidates", type=Path)
    parser.add_argument("--setting", default="0.5,current,1.5")
    parser.add_argument("--grid", type=Path, default=None)
    parser.add_argument("--out", default="docs/results/diagnostics/value_check/value_check.json")
    args = parser.parse_args()
    cell = json.loads(args.cell.read_text())
    cands = json.loads(args.candidates.read_text())
    grid = json.loads(args.grid.read_text()) if args.grid else cands
    for path, other in ((args.candidates, cands), (args.grid, grid)):
        if other["dataset"]["content_hash"] != cell["dataset"]["training_split_hash"]:
            raise SystemExit(
                f"{path}: its run trained on {other['dataset']['content_hash'][:12]}…, "
                f"{args.cell}'s on {cell['dataset']['training_split_hash'][:12]}…: not one model"
            )
        # (a later version's config may add fields, at their defaults)
        differ = sorted(k for k in cell["config"] if other["config"].get(k) != cell["config"][k])
        if differ:
            raise SystemExit(f"{path}: its run's config differs from {args.cell}'s in {differ}")
    fraction, history, factor = args.setting.split(",")
    chosen: dict[str, Any] | None = next(
        (
            s
            for s in cands["settings"]
            if s["window_fraction"] == float(fraction)
            and s["candidate_history"] == history
            and s["target_factor"] == float(factor)
        ),
        None,
    )
    if chosen is None:
        raise SystemExit(f"--setting {args.setting}: not among {args.candidates}'s settings")
    value = cell["acting_position"]
    write_json(
        Path(args.out),
        {
            "command": command_line(),
            "code_version": cell["code_version"],
            "summary_code_version": code_version(),
            "task": cell["task"],
            "dataset_hash": cell["dataset"]["content_hash"],
            "training_split_hash": cell["dataset"]["training_split_hash"],
            "config": cell["config"],
            "acting_position_spearman": value["spearman"],
            "acting_position_mean_abs_error_over_range": value["mean_abs_error_over_range"],
            "acting_position_steps": value["steps"],
            "td_share_loss": cell["training"]["td_share_loss"],
            "td_share_grad": cell["training"]["td_share_grad"],
            "score": cell["score"],
            "candidate_setting": {
                "window_fraction": chosen["window_fraction"],
                "candidate_history": chosen["candidate_history"],
                "target_factor": chosen["target_factor"],
                "num_candidates": cands["num_candidates"],
            },
            "candidate_action_spread": chosen["action_spread"],
            "candidate_return_spread": chosen["realised_std"],
            "candidate_return_relative_range": chosen["realised_relative_range"],
            "candidate_ranking_spearman": chosen["ranking_spearman"],
            "candidate_ranking_states": chosen["ranking_states"],
            "candidate_settings": [
                {k: v for k, v in s.items() if k != "rows"} for s in grid["settings"]
            ],
            "value_check_command": cell["command"],
            "candidates_command": cands["command"],
            "candidate_grid_command": grid["command"],
        },
    )


if __name__ == "__main__":
    main()
