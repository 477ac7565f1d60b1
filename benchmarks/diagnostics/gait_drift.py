"""Does a policy drift from the gait of the episode it was asked to match? Speed over time.

    python -m benchmarks.diagnostics.gait_drift CHECKPOINT [CHECKPOINT …] \\
        [--episodes 10] [--bin 100] [--out docs/results/diagnostics/gait_drift/x.json]

For a locomotion task, one observation is the robot's forward velocity (Hopper's index 5,
Walker2d's and HalfCheetah's 8, as Gymnasium's v5 environments lay it out). This script
records its mean per ``--bin`` steps of the episode:

- in the data: over every episode still running at that step; over the episode with the
  data's best return (the target the E1 cells ask for); and in the 50 steps before an
  episode's end, for the episodes that end in a fall (terminated) and the ones cut off;
- for each CHECKPOINT (a run folder or one of its checkpoint folders), played as the E1
  cells play it: ``--episodes`` episodes, env ``i`` seeded ``i``, target = the data's best
  return, Doctor's double check at N = 64, MTM and DT on the token alone; with its
  episodes' returns and lengths.

A policy that keeps the best episode's pace conditions on the return it was asked for; one
whose speed follows the data's average over time imitates the population of episodes,
which here speeds up before it falls.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

import doctor_rl
from benchmarks.diagnostics.common import write_run_result
from doctor_rl.data.loaders import load as load_dataset
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.envs import make_env
from doctor_rl.evaluate import lockstep

# The forward-velocity observation of each robot (Gymnasium v5, positions excluded).
FORWARD_VELOCITY = {"hopper": 5, "walker2d": 8, "halfcheetah": 8}


def velocity_index(task: str) -> int:
    robot = task.split("-")[0]
    if robot not in FORWARD_VELOCITY:
        raise SystemExit(
            f"gait_drift: task {task!r} has no forward-velocity observation here "
            f"(robots: {', '.join(sorted(FORWARD_VELOCITY))})"
        )
    return FORWARD_VELOCITY[robot]


def binned(times: np.ndarray, values: np.ndarray, width: int) -> list[dict[str, Any]]:
    """Mean of ``values`` per ``width``-step bin of ``times`` (bins with no step left out)."""
    rows = []
    for start in range(0, int(times.max()) + 1, width):
        inside = (times >= start) & (times < start + width)
        if inside.any():
            rows.append(
                {"from": start, "steps": int(inside.sum()), "mean": float(values[inside].mean())}
            )
    return rows


def data_profile(data: Any, index: int, width: int) -> dict[str, Any]:
    lengths, starts = data.episode_lengths, data.episode_starts[:-1]  # (ends appended)
    speed = data.observations[:, index]
    times = data.timesteps
    left = np.repeat(lengths, lengths) - 1 - times  # steps to the episode's end
    ended_in_fall = data.terminations[starts + lengths - 1].astype(bool)
    fell = np.repeat(ended_in_fall, lengths)
    returns = data.episode_returns()
    best = int(np.argmax(returns))
    own = slice(int(starts[best]), int(starts[best] + lengths[best]))
    return {
        "all_episodes": binned(times, speed, width),
        "best_episode": {
            "index": best,
            "return": float(returns[best]),
            "length": int(lengths[best]),
            "bins": binned(np.arange(lengths[best]), speed[own], width),
        },
        "last_50_steps_mean": {
            "fell": float(speed[(left < 50) & fell].mean()) if fell.any() else None,
            "cut_off": float(speed[(left < 50) & ~fell].mean()) if (~fell).any() else None,
            "episodes_that_fell": int(ended_in_fall.sum()),
            "episodes": len(lengths),
        },
    }


def play(agent: Any, index: int, episodes: int, width: int) -> dict[str, Any]:
    target = agent.normalization.dataset_return_max
    policy = agent.batched_policy(np.full(episodes, target), DoubleCheckConfig(64), seed=0)
    envs = [make_env(agent.task) for _ in range(episodes)]
    observations = np.stack([env.reset(seed=i)[0] for i, env in enumerate(envs)])
    times, speeds = [], []
    returns, lengths = np.zeros(episodes), np.zeros(episodes, dtype=int)
    for step in lockstep(policy, envs, observations):
        running = np.flatnonzero(step.stepped)
        times.append(np.full(len(running), step.t))
        speeds.append(step.next_observations[running, index])
        returns += step.rewards
        lengths[running] += 1
    return {
        "normalized_mean": float(agent.task.reference().normalize(returns).mean()),
        "returns": [round(float(r), 1) for r in returns],
        "lengths": lengths.tolist(),
        "bins": binned(np.concatenate(times), np.concatenate(speeds), width),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--bin", type=int, default=100)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    started = time.perf_counter()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)  # before the episodes
    rows, agent, data = [], None, None
    for path in args.checkpoints:
        agent = doctor_rl.load(path)
        index = velocity_index(agent.config.task)
        if data is None:
            dataset = agent.config.dataset or agent.config.task
            data = data_profile(load_dataset(dataset, task=agent.config.task), index, args.bin)
        played = play(agent, index, args.episodes, args.bin)
        rows.append({"checkpoint": str(agent.checkpoint), "method": agent.config.method, **played})
        print(
            path,
            f"{played['normalized_mean']:.1f};",
            " ".join(f"{b['from']}:{b['mean']:.2f}" for b in played["bins"]),
            flush=True,
        )
    assert agent is not None
    write_run_result(
        args.out,
        args.checkpoints[0],
        agent,
        started,
        velocity_observation=index,
        bin_steps=args.bin,
        data_profile=data,
        checkpoints=rows,
    )


if __name__ == "__main__":
    main()
