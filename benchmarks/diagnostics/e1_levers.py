"""Which 0.2 change moved an E1 cell? One config switch at a time, same budget (issue 21).

Trains a method at the ``cpu`` preset on a task with one or more TrainConfig fields
changed, evaluates its last checkpoint as the benchmark does (10 episodes seeded 0…9,
target = the data's best return in token units, Doctor's double check N = 64, MTM and
DT with their single token), and appends one JSON line to ``--out``.

    python -m benchmarks.diagnostics.e1_levers --task hopper-medium-replay --method mtm \\
        --config '{"recon_loss": "masked"}' --out docs/results/e1_benchmark/v02_cpu5k/levers.jsonl
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from doctor_rl.agent import load
from doctor_rl.core.files import write_text_atomic
from doctor_rl.core.provenance import code_version
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.evaluate import evaluate
from doctor_rl.methods import preset
from doctor_rl.train import Trainer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="hopper-medium-replay")
    parser.add_argument("--method", default="mtm", choices=("doctor", "mtm", "dt"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--config", default="{}", help="TrainConfig fields to change, as JSON.")
    parser.add_argument("--runs", type=Path, default=Path("runs/e1_levers"))
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    changed = json.loads(args.config)
    for key in ("mask_ratios", "mask_mode_weights", "betas"):
        if key in changed:
            changed[key] = tuple(changed[key])
    config = preset("cpu", task=args.task, method=args.method, seed=args.seed, **changed)
    label = "_".join(f"{k}-{v}" for k, v in sorted(json.loads(args.config).items())) or "default"
    run = args.runs / f"{args.task}__{args.method}__s{args.seed}__{label}".replace(" ", "")
    started = time.perf_counter()
    if not (run / "train_summary.json").exists():
        Trainer(config, run, progress=False).train(resume=True)  # resumes an interrupted run
    train_s = time.perf_counter() - started
    agent = load(run)
    target = agent.normalization.dataset_return_max
    result = evaluate(agent, target, episodes=10, seed=0, double_check=DoubleCheckConfig(64))
    row = {
        "task": args.task,
        "method": args.method,
        "seed": args.seed,
        "changed": json.loads(args.config),
        "target_return": target,
        "normalized_mean": float(result.normalized.mean()),
        "normalized_std": float(result.normalized.std()),
        "return_mean": result.mean,
        "dataset": agent.dataset_record["content_hash"],
        "config": config.to_dict(),
        "train_wall_s": round(train_s, 1),
        "code_version": code_version(),
    }
    previous = args.out.read_text() if args.out.exists() else ""
    write_text_atomic(args.out, previous + json.dumps(row) + "\n")
    print(f"{args.method} {label}: {row['normalized_mean']:.1f} ± {row['normalized_std']:.1f}")


if __name__ == "__main__":
    main()
