"""Choose the main job's stage and budget by measurement (issue 23).

Runs the main job (``doctor_rl.experiments.quickstart.run_quickstart``: same dataset,
targets, episodes and evaluation) for each configuration asked for and appends one row
per run to ``--out`` (JSON lines) with the dial's measures: does the achieved return
rise with the target at every step inside the data's range, and the mean |achieved −
target| as a share of the range (the bar: rises everywhere, ≤ 15 %). Wall times are
only comparable between runs made alone on the machine; each row says how many other
busy processes there were.

    python -m benchmarks.diagnostics.quickstart_stage --method doctor --steps 2000 --width 128 \\
        --out docs/results/quickstart/stages/runs.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from doctor_rl.core.files import write_text_atomic
from doctor_rl.experiments.quickstart import DEFAULT_TASK, run_quickstart


def _busy_processes() -> int:
    """Other processes using a CPU now (from /proc): > 0 means the wall times are slow."""
    busy = 0
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] == "R" and int(pid) != os.getpid():
            busy += 1
    return busy


def report(rows_path: Path) -> str:
    """The runs of ``rows_path`` as one markdown table (``--report``)."""
    rows = [json.loads(line) for line in rows_path.read_text().splitlines() if line.strip()]
    names = ["p10", "p30", "p50", "p70", "p90", "max", "1.25×max"]
    targets = rows[0]["targets"]
    head = " | ".join(f"{n} ({t:.0f})" for n, t in zip(names, targets, strict=True))
    lines = [
        f"| method | steps | width | seed | {head} | rises | error (% of range) | train s | busy |",
        "|---|---|---|---|" + "---|" * len(names) + "---|---|---|---|",
    ]
    for row in sorted(rows, key=lambda r: (r["method"], r["steps"], r["width"], r["seed"])):
        dial = row["dial"]
        if row["targets"] == targets:
            cells = " | ".join(f"{a:.0f}" for a in row["achieved"])
        else:  # other data (another seed): its own targets beside what it achieved
            cells = " | ".join(
                f"{a:.0f} (of {t:.0f})"
                for a, t in zip(row["achieved"], row["targets"], strict=True)
            )
        lines.append(
            f"| {row['method']} | {row['steps']} | {row['width']} | {row['seed']} | {cells} | "
            f"{'yes' if dial['rises_at_every_step'] else 'no'} | "
            f"{100 * dial['mean_abs_error_share_of_range']:.1f} | {row['train_wall_s']:.0f} | "
            f"{row['other_busy_processes']} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default=DEFAULT_TASK)
    parser.add_argument("--method", default="doctor", choices=("doctor", "mtm", "dt"))
    parser.add_argument("--steps", type=int, default=3500)
    parser.add_argument("--width", type=int, default=128)
    parser.add_argument("--num-candidates", type=int, default=16)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--config", default="{}", help="More TrainConfig fields, as JSON.")
    parser.add_argument("--runs", default="runs/quickstart_stages", help="Where runs go.")
    parser.add_argument("--out", type=Path, required=True, help="JSON lines to append to.")
    parser.add_argument(
        "--report", action="store_true", help="Only print --out's runs as a markdown table."
    )
    args, _ = parser.parse_known_args()
    if args.report:
        print(report(args.out))
        return
    args = parser.parse_args()
    extra = json.loads(args.config)
    name = f"{args.task}_{args.method}_s{args.steps}_w{args.width}_N{args.num_candidates}"
    if args.seed:
        name += f"_seed{args.seed}"
    if extra:
        name += "_" + "_".join(f"{k}-{v}" for k, v in sorted(extra.items()))
    busy = _busy_processes()
    summary = run_quickstart(
        Path(args.runs) / name,
        task=args.task,
        seed=args.seed,
        episodes=args.episodes,
        num_candidates=args.num_candidates,
        progress=False,
        method=args.method,
        steps=args.steps,
        warmup_steps=min(500, args.steps // 10),
        checkpoint_every=args.steps,
        model={"width": args.width, "value_width": args.width},
        **extra,
    )
    row = {
        "name": name,
        "command": "python -m benchmarks.diagnostics.quickstart_stage "
        + " ".join(
            f"--{k.replace('_', '-')} {v}"
            for k, v in vars(args).items()
            if k not in ("out", "report")
        ),
        "task": args.task,
        "method": args.method,
        "steps": args.steps,
        "width": args.width,
        "num_candidates": args.num_candidates,
        "extra": extra,
        "dataset": summary["dataset"],
        "targets": [r["target_return"] for r in summary["rows"]],
        "achieved": [r["achieved_return"] for r in summary["rows"]],
        "achieved_std": [r["achieved_return_std"] for r in summary["rows"]],
        "dial": summary["dial"],
        "config": summary["config"],  # the full TrainConfig (discount, sizes, budget)
        "double_check": summary["double_check"],  # MTM and DT ignore it (one token)
        "train_wall_s": summary["train_wall_s"],
        "eval_wall_s": summary["eval_wall_s"],
        "other_busy_processes": busy,
        "code_version": summary["code_version"],
        "seed": args.seed,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    previous = args.out.read_text() if args.out.exists() else ""
    write_text_atomic(args.out, previous + json.dumps(row) + "\n")
    dial = summary["dial"]
    print(
        f"{name}: achieved {row['achieved']} for {row['targets']}; rises "
        f"{dial['rises_at_every_step']}, error {100 * dial['mean_abs_error_share_of_range']:.1f}% "
        f"of the range; train {row['train_wall_s']} s, eval {row['eval_wall_s']} s "
        f"({busy} other busy processes)"
    )


if __name__ == "__main__":
    main()
