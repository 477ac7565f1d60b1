"""Evaluation time of Doctor, MTM and DT, as E1 evaluates a checkpoint, in one run.

    python -m benchmarks.perf.evaluation [--tasks maze2d-umaze hopper-medium] [--episodes 10]

Each method's `cpu`-preset model (trained one step on synthetic windows of the task's
sizes: the cost of acting does not depend on the weights) is evaluated as the benchmark
evaluates a cell: ``--episodes`` lockstep episodes, Doctor with the double check at
N = 64 (alignment), MTM with its single return token, DT with its own. The time spent
choosing actions (every ``policy.act``) and in the environments is recorded apart.
Episodes of different methods can have different lengths (an untrained Hopper falls
early), so the ratios compare time per environment step; on Maze2D every episode runs
its 300 steps and the two ratios agree. Writes docs/results/perf/perf_evaluation.json and
regenerates perf.md. Run on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

import doctor_rl
from benchmarks.perf.common import RESULTS, publish
from benchmarks.perf.train_step import synthetic
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.evaluate import evaluate
from doctor_rl.methods import preset
from doctor_rl.train import Trainer


class TimedAgent:
    """An agent whose policies add the time of every ``act`` to ``act_s``."""

    def __init__(self, agent: Any):
        self.agent, self.act_s, self.calls = agent, 0.0, 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.agent, name)

    @property
    def task(self) -> Any:
        return self.agent.task

    @property
    def config(self) -> Any:
        return self.agent.config

    def batched_policy(self, *args: Any, **kwargs: Any) -> Any:
        policy = self.agent.batched_policy(*args, **kwargs)
        act = policy.act

        def timed_act(*a: Any, **k: Any) -> Any:
            started = time.perf_counter()
            out = act(*a, **k)
            self.act_s += time.perf_counter() - started
            self.calls += 1
            return out

        policy.act = timed_act
        return policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["maze2d-umaze", "hopper-medium"])
    parser.add_argument("--methods", nargs="+", default=["doctor", "mtm", "dt"])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--num-candidates", type=int, default=64)
    parser.add_argument("--out", type=Path, default=RESULTS / "perf_evaluation.json")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for task in args.tasks:
            dataset = synthetic(task)
            for method in args.methods:
                config = preset("cpu", task=task, method=method, steps=1, checkpoint_every=1)
                run = Path(tmp) / f"{task}-{method}"
                Trainer(config, run, dataset=dataset, progress=False).train()
                agent = TimedAgent(doctor_rl.load(run))
                check = DoubleCheckConfig(num_candidates=args.num_candidates, mode="alignment")
                target = float(agent.normalization.dataset_return_max)
                started = time.perf_counter()
                result = evaluate(agent, target, args.episodes, seed=0, double_check=check)
                wall = time.perf_counter() - started
                steps = int(result.lengths.sum())
                row = {
                    "task": task,
                    "method": method,
                    "num_candidates": args.num_candidates if method == "doctor" else 1,
                    "episodes": args.episodes,
                    "env_steps": steps,
                    "lockstep_steps": agent.calls,
                    "wall_s": wall,
                    "act_s": agent.act_s,
                    "rest_s": wall - agent.act_s,  # environments, bookkeeping
                    "ms_per_env_step": 1000 * wall / steps,
                    "act_ms_per_lockstep_step": 1000 * agent.act_s / max(agent.calls, 1),
                }
                print(row, flush=True)
                rows.append(row)
    ratios = []
    for task in args.tasks:
        by = {r["method"]: r for r in rows if r["task"] == task}
        if "doctor" in by and "mtm" in by:
            doctor, mtm = by["doctor"], by["mtm"]
            ratios.append(
                {
                    "task": task,
                    "wall": doctor["wall_s"] / mtm["wall_s"],
                    "per_env_step": doctor["ms_per_env_step"] / mtm["ms_per_env_step"],
                    "act_per_lockstep_step": doctor["act_ms_per_lockstep_step"]
                    / mtm["act_ms_per_lockstep_step"],
                }
            )
    publish(args.out, rows, doctor_over_mtm=ratios)


if __name__ == "__main__":
    torch.manual_seed(0)
    np.random.seed(0)
    main()
