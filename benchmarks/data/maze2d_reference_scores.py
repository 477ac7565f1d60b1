"""Measure the local Maze2D reference scores (random policy and noise-free controller).

    python -m benchmarks.data.maze2d_reference_scores [--episodes 100] [--seed 0]

Writes docs/results/datasets/maze2d_reference_scores.json; src/doctor_rl/tasks.py holds the
same numbers (a test checks they agree).
"""

from __future__ import annotations

import argparse
import time

from benchmarks.paths import DATASETS
from doctor_rl.core.files import write_json
from doctor_rl.core.provenance import code_version, package_versions
from doctor_rl.data.maze2d import reference_returns
from doctor_rl.tasks import task_names

OUT = DATASETS / "maze2d_reference_scores.json"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    results: dict[str, dict[str, float]] = {}
    for name in task_names("maze2d"):
        started = time.perf_counter()
        row: dict[str, float] = {}
        for policy in ("random", "controller"):
            returns = reference_returns(name, policy, episodes=args.episodes, seed=args.seed)
            row[f"{policy}_mean"] = round(float(returns.mean()), 3)
            row[f"{policy}_std"] = round(float(returns.std()), 3)
        row["seconds"] = round(time.perf_counter() - started, 1)
        results[name] = row
        print(name, row, flush=True)
    payload = {
        "command": "python -m benchmarks.data.maze2d_reference_scores "
        f"--episodes {args.episodes} --seed {args.seed}",
        "protocol": "doctor_rl.envs.make_env: fixed D4RL goal cell (exact centre), random "
        "start, D4RL episode length; min = uniform random policy, max = noise-free "
        "waypoint controller; episode seeds seed..seed+episodes-1",
        "episodes": args.episodes,
        "seed": args.seed,
        "code_version": code_version(),
        "package_versions": package_versions(),
        "results": results,
    }
    write_json(OUT, payload)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
