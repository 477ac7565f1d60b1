"""Which candidate does the double check's ``argmin |q − R_t|`` pick, and why?

    python -m benchmarks.diagnostics.choice_bias RUN [--targets 752,1127,2251] [--num-candidates 64]
        [--window-fraction 0.5] [--candidate-history shifted]
        [--out docs/results/diagnostics/choice_bias.json]

Plays one episode (seed 0) per target with the double check (fp32) and records per
step whether every candidate's q lies below R_t (then the rule is ``argmax q``), above
it (``argmin q``) or around it, which index was chosen, the chosen candidate's return
offset R_i − R_t and q − R_t; and the episode's return.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import doctor_rl
from benchmarks.diagnostics.common import play_double_check, write_run_result
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.experiments import controls  # noqa: F401  (registers the "shifted" windows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("--targets", default="752,1127,2251")
    parser.add_argument("--num-candidates", type=int, default=64)
    parser.add_argument("--window-fraction", type=float, default=0.5)
    parser.add_argument("--candidate-history", default="shifted")
    parser.add_argument("--out", default="docs/results/diagnostics/choice_bias.json")
    args = parser.parse_args()
    started = time.perf_counter()
    agent = doctor_rl.load(args.run)
    rows = []
    for target in [float(v) for v in args.targets.split(",") if v.strip()]:
        check = DoubleCheckConfig(
            num_candidates=args.num_candidates,
            return_window_fraction=args.window_fraction,
            candidate_history=args.candidate_history,
        )
        below = above = at_max = at_min = 0
        offsets, q_minus_target = [], []
        episode_return = 0.0
        steps = 0
        for current, chosen, reward in play_double_check(agent, target, check):
            q, index = chosen["q"][0], int(chosen["chosen"][0])
            below += int(q.max() < current)
            above += int(q.min() > current)
            at_max += int(index == int(q.argmax()))
            at_min += int(index == int(q.argmin()))
            offsets.append(float(chosen["returns"][0][index] - current))
            q_minus_target.append(float(q[index] - current))
            episode_return += reward
            steps += 1
        row = {
            "target": target,
            "episode_return": episode_return,
            "steps": steps,
            "share_all_q_below_target": below / steps,
            "share_all_q_above_target": above / steps,
            "share_chosen_is_argmax_q": at_max / steps,
            "share_chosen_is_argmin_q": at_min / steps,
            "chosen_return_offset_mean": float(np.mean(offsets)),
            "chosen_q_minus_target_mean": float(np.mean(q_minus_target)),
        }
        rows.append(row)
        print(row, flush=True)
    write_run_result(
        args.out,
        args.run,
        agent,
        started,
        num_candidates=args.num_candidates,
        window_fraction=args.window_fraction,
        candidate_history=args.candidate_history,
        rows=rows,
    )


if __name__ == "__main__":
    main()
