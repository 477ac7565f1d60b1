"""How different are the double check's N candidate actions, and does q follow their returns?

    python -m benchmarks.diagnostics.candidate_spread RUN [--steps 150] [--num-candidates 64]
        [--fractions 0.05,0.5] [--targets 0.5,1.3] [--out docs/results/diagnostics/candidate_spread.json]

For each δ (as a fraction of the data's best return), each kind of candidate window
(``current``: only the current return token differs; ``shifted``: the past return
tokens move with it) and each target (a multiple of the data's best return), plays one
episode (seed 0) with the double check in fp32 and records per step the spread of the
N candidate actions (std over candidates, mean over action dimensions), the std of
their q (return units) and the Pearson correlation between the candidates' returns
R_i and their q. If the actions hardly differ, no choice among them can move the
achieved return, whatever q says.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import doctor_rl
from benchmarks.diagnostics.common import floats, play_double_check, write_run_result
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.experiments import controls  # noqa: F401  (registers the "shifted" windows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--num-candidates", type=int, default=64)
    parser.add_argument("--fractions", default="0.05,0.5")
    parser.add_argument("--targets", default="0.5,1.3")
    parser.add_argument("--out", default="docs/results/diagnostics/candidate_spread.json")
    args = parser.parse_args()
    started = time.perf_counter()
    agent = doctor_rl.load(args.run)
    best = agent.normalization.dataset_return_max
    rows = []
    for fraction in floats(args.fractions):
        for history in ("current", "shifted"):
            for factor in floats(args.targets):
                check = DoubleCheckConfig(
                    num_candidates=args.num_candidates,
                    return_window_fraction=fraction,
                    candidate_history=history,
                )
                spread, q_std, corr = [], [], []
                for _, chosen, _ in play_double_check(agent, factor * best, check, args.steps):
                    spread.append(float(chosen["actions"][0].std(axis=0).mean()))
                    q = chosen["q"][0]
                    q_std.append(float(q.std()))
                    if q.std() > 0:
                        corr.append(float(np.corrcoef(chosen["returns"][0], q)[0, 1]))
                row = {
                    "window_fraction": fraction,
                    "candidate_history": history,
                    "target": factor * best,
                    "target_factor": factor,
                    "steps": len(spread),
                    "action_std_mean": float(np.mean(spread)),
                    "q_std_mean": float(np.mean(q_std)),
                    "corr_return_q_mean": float(np.mean(corr)) if corr else None,
                }
                rows.append(row)
                print(row, flush=True)
    write_run_result(
        args.out,
        args.run,
        agent,
        started,
        num_candidates=args.num_candidates,
        data_best_return=best,
        rows=rows,
    )


if __name__ == "__main__":
    main()
