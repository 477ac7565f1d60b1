"""How many distinct q values the double check sees per step, in bf16 and in fp32.

    python -m benchmarks.diagnostics.q_resolution RUN [--steps 200] [--num-candidates 64]
        [--window-fraction 0.05] [--out docs/results/diagnostics/q_resolution.json]

Plays one episode (seed 0, target = the data's best return) with the double check
twice, once with the proposing pass in bf16 (``DoubleCheckConfig(bf16=True)``) and once
all in fp32 (the default), and records per step the number of distinct candidate
actions and q among the N candidates and the q spread (max − min, return units).

Before the value pass was taken out of the autocast (commit 49eaa18) the bf16 run had
bf16 q, which tied at most steps (``docs/results/diagnostics/q_resolution_hopper-mr_{5k,20k}.json``,
``maze2d-umaze.json``); since then q is fp32 in both runs and the bf16 run shows how
far bf16 rounds the proposals themselves.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import doctor_rl
from benchmarks.diagnostics.common import play_double_check, write_run_result
from doctor_rl.doctor.double_check import DoubleCheckConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--num-candidates", type=int, default=64)
    parser.add_argument("--window-fraction", type=float, default=0.05)
    parser.add_argument("--out", default="docs/results/diagnostics/q_resolution.json")
    args = parser.parse_args()
    started = time.perf_counter()
    agent = doctor_rl.load(args.run)
    target = agent.normalization.dataset_return_max
    rows = {}
    for bf16 in (True, False):
        check = DoubleCheckConfig(
            num_candidates=args.num_candidates,
            return_window_fraction=args.window_fraction,
            bf16=bf16,
        )
        distinct, spread, distinct_actions = [], [], []
        for _, candidates, _ in play_double_check(agent, target, check, args.steps):
            q = candidates["q"][0]
            distinct.append(len(np.unique(q)))
            distinct_actions.append(len(np.unique(candidates["actions"][0], axis=0)))
            spread.append(float(q.max() - q.min()))
        name = "bf16" if bf16 else "fp32"
        rows[name] = {
            "steps": len(distinct),
            "distinct_q_mean": float(np.mean(distinct)),
            "distinct_actions_mean": float(np.mean(distinct_actions)),
            "distinct_q_min": int(np.min(distinct)),
            "steps_all_tied": int(np.sum(np.array(distinct) == 1)),
            "q_spread_mean": float(np.mean(spread)),
        }
        print(name, rows[name], flush=True)
    write_run_result(
        args.out,
        args.run,
        agent,
        started,
        num_candidates=args.num_candidates,
        window_fraction=args.window_fraction,
        target=target,
        return_scale=agent.normalization.return_scale,
        results=rows,
    )


if __name__ == "__main__":
    main()
