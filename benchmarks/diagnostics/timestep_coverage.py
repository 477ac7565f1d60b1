"""Does a policy fail where its data's timesteps run out? Evaluation with the timestep clamped.

    python -m benchmarks.diagnostics.timestep_coverage CHECKPOINT [CHECKPOINT …] \\
        [--clamps 400,600] [--episodes 10] [--out docs/results/diagnostics/timestep_coverage/x.json]

Each CHECKPOINT (a run folder or one of its checkpoint folders) is evaluated as the E1
cells are (``--episodes`` episodes, env ``i`` seeded ``i``, target = the data's best
return, Doctor's double check at N = 64; MTM and DT act on the token alone), once as
trained (the timestep fed to the model clamped at the data's longest episode, which is
what acting always does), once per ``--clamps`` value c (timesteps past c are fed as
c), and once with the return token held at the target instead of decreasing by each
reward. Records each variant's returns and episode lengths, and the data's coverage: its
episode-length percentiles and the share of its steps at t ≥ c. If a policy falls at
about the step where the data thins out and clamping the timestep lets it go on, the
failure is the embedding of timesteps the data hardly trained, not the states.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

import doctor_rl
from benchmarks.diagnostics.common import write_run_result
from doctor_rl.data.loaders import load as load_dataset
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.evaluate import evaluate


def coverage(lengths: np.ndarray, clamps: list[int]) -> dict[str, Any]:
    """Episode-length percentiles of the data and the share of its steps at t ≥ c."""
    steps = float(lengths.sum())
    return {
        "episodes": len(lengths),
        "length_percentiles": {
            str(q): float(np.percentile(lengths, q)) for q in (0, 10, 50, 90, 99, 100)
        },
        "share_of_steps_at_or_after": {
            str(c): round(float(np.maximum(lengths - c, 0).sum() / steps), 5) for c in clamps
        },
    }


class _HeldToken:
    """The agent as :func:`evaluate` sees it, except that its policy's return token stays
    at the target it was asked for (the bound is set to [R_0, R_0]): the control that says
    whether a failure follows the token's fall rather than the step count."""

    def __init__(self, agent: Any):
        self._agent = agent

    def __getattr__(self, name: str) -> Any:
        return getattr(self._agent, name)

    def batched_policy(self, targets: np.ndarray, double_check: Any = None, seed: int = 0) -> Any:
        policy = self._agent.batched_policy(targets, double_check, seed)
        held = np.asarray(policy.initial_targets, dtype=float)
        policy.token_bounds = (held, held)
        return policy


def play(agent: Any, clamp: int | None, episodes: int, hold: bool = False) -> dict[str, Any]:
    """One evaluation at the data's best return, the timestep clamped at ``clamp``
    (None: as the run acts, at its data's longest episode); ``hold``: the return token
    held at the target instead of R ← R − r."""
    trained = agent.normalization
    if clamp is not None:
        agent.normalization = dataclasses.replace(trained, max_timestep=clamp)
    try:
        result = evaluate(
            _HeldToken(agent) if hold else agent,
            trained.dataset_return_max,
            episodes=episodes,
            seed=0,
            double_check=DoubleCheckConfig(64),
        )
    finally:
        agent.normalization = trained
    return {
        "max_timestep": agent.normalization.max_timestep if clamp is None else clamp,
        "token": "held at the target" if hold else "R <- R - r (bounded), as acting does",
        # Unrounded: a reader rounds once, to what it shows (as `doctor-rl report` does).
        "normalized_mean": float(result.normalized.mean()),
        "normalized_std": float(result.normalized.std()),
        "returns": [round(float(r), 1) for r in result.returns],
        "lengths": [int(n) for n in result.lengths],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--clamps", default="400,600")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    started = time.perf_counter()
    clamps = [int(c) for c in args.clamps.split(",")]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)  # before the evaluations
    rows, agent, data = [], None, None
    for path in args.checkpoints:
        agent = doctor_rl.load(path)
        if data is None:
            dataset = agent.config.dataset or agent.config.task
            data = coverage(load_dataset(dataset, task=agent.config.task).episode_lengths, clamps)
        variants = [play(agent, None, args.episodes)]
        variants += [play(agent, c, args.episodes) for c in clamps]
        variants.append(play(agent, None, args.episodes, hold=True))
        rows.append(
            {
                "checkpoint": str(agent.checkpoint),
                "method": agent.config.method,
                "seed": agent.config.seed,
                "dataset": agent.dataset_record.get("content_hash"),
                "config": agent.config.to_dict(),
                "variants": variants,
            }
        )
        print(
            path,
            " | ".join(
                f"t ≤ {v['max_timestep']}{' (held token)' if 'held' in v['token'] else ''}: "
                f"{v['normalized_mean']:.1f}, "
                f"median length {np.median(v['lengths']):.0f}"
                for v in variants
            ),
            flush=True,
        )
    assert agent is not None
    write_run_result(
        args.out, args.checkpoints[0], agent, started, data_coverage=data, checkpoints=rows
    )


if __name__ == "__main__":
    main()
