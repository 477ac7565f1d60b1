"""What the diagnostics of a trained run share: playing one episode with the double
check, and the provenance written with their rows."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.paths import command_line
from doctor_rl.core.files import write_json
from doctor_rl.core.provenance import code_version
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.envs import make_env
from doctor_rl.evaluate import lockstep


def floats(text: str) -> list[float]:
    """A comma-separated list of numbers (a script's option)."""
    return [float(v) for v in text.split(",") if v.strip()]


def play_double_check(
    agent: Any,
    target: float,
    check: DoubleCheckConfig,
    max_steps: int | None = None,
    seed: int = 0,
) -> Iterator[tuple[float, dict[str, np.ndarray], float]]:
    """One episode (environment and candidate draws seeded ``seed``) of the double
    check aiming at ``target``; after every step yields the step's target R_t, the
    policy's ``last_candidates`` (returns, q, chosen, actions) and the reward. Stops at
    the episode's end or after ``max_steps``."""
    policy = agent.batched_policy(np.array([target]), check, seed=seed)
    env = make_env(agent.task)
    obs, _ = env.reset(seed=seed)
    for step in lockstep(policy, [env], np.asarray(obs)[None].copy(), max_steps):
        assert step.targets is not None
        yield float(step.targets[0]), policy.last_candidates, float(step.rewards[0])


def write_run_result(out: str, run: str, agent: Any, started: float, **fields: Any) -> None:
    """Write ``fields`` to ``out`` (atomically) with the command that was run, the run's
    task, dataset record and config, the code version and the wall time since
    ``started`` (a ``time.perf_counter()``)."""
    write_json(
        Path(out),
        {
            "command": command_line(),
            "run": str(run),
            "task": agent.task.name,
            "dataset": agent.dataset_record,
            "config": agent.config.to_dict(),
            **fields,
            "code_version": code_version(),
            "wall_s": round(time.perf_counter() - started, 1),
        },
    )
