"""Evaluation: several seeded episodes in parallel, one batched forward pass per step.

The episodes run in lockstep in a list of environments (each seeded
``seed + i``), so the double check of all of them is one model call; an episode
that ends early is kept out of the statistics from then on. The result records
task, dataset hash, checkpoint, config, seed, code version and every episode's
return.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from doctor_rl.core.files import write_json
from doctor_rl.core.provenance import code_version
from doctor_rl.data.normalization import Normalization
from doctor_rl.doctor.double_check import (
    DoubleCheckConfig,
)
from doctor_rl.envs import make_env
from doctor_rl.history import ReturnConditionedHistory
from doctor_rl.tasks import LOCAL_LABEL, Task


class EvaluatedAgent(Protocol):
    """What the evaluator needs of an agent: :class:`doctor_rl.agent.Agent`, or a
    baseline from another library (``doctor_rl.external.d3rlpy_adapter``)."""

    checkpoint: Path
    dataset_record: dict[str, Any]
    normalization: Normalization

    @property
    def task(self) -> Task: ...

    @property
    def config(self) -> Any: ...  # .discount, .method, .to_dict()

    def batched_policy(
        self, target_returns: np.ndarray, double_check: Any = None, seed: int = 0
    ) -> Any: ...


@dataclass
class EvalResult:
    target_return: float
    returns: np.ndarray
    discounted_returns: np.ndarray
    lengths: np.ndarray
    normalized: np.ndarray
    payload: dict[str, Any]

    @property
    def mean(self) -> float:
        return float(self.returns.mean())

    @property
    def std(self) -> float:
        return float(self.returns.std())

    def save(self, path: Path) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, self.payload)
        return path


@dataclass
class LockstepStep:
    """One step of E environments in lockstep (:func:`lockstep`)."""

    t: int  # the step's index, from 0
    observations: np.ndarray  # (E, obs_dim) the step acted on
    actions: np.ndarray  # (E, act_dim); rows of environments that had ended are unused
    rewards: np.ndarray  # (E,); 0 where the environment had ended
    terminated: np.ndarray  # (E,) bool
    truncated: np.ndarray  # (E,) bool
    stepped: np.ndarray  # (E,) bool: the environments this step ran
    next_observations: np.ndarray  # (E, obs_dim) after the step
    targets: np.ndarray | None  # (E,) the return token before the step (None: no token)


def lockstep(
    policy: Any, envs: Sequence[Any], observations: np.ndarray, max_steps: int | None = None
) -> Iterator[LockstepStep]:
    """The episode loop evaluation, fine-tuning and the diagnostics share: one
    ``policy.act`` for the E environments (those that have ended cost the double check
    nothing), a step of each running environment, ``policy.observe`` of the rewards; until
    every episode has ended (or ``max_steps``). ``observations`` (E, obs_dim) are the
    reset observations and are updated in place."""
    total = len(envs)
    active = np.ones(total, dtype=bool)
    conditioned = isinstance(policy, ReturnConditionedHistory)
    t = 0
    while active.any() and (max_steps is None or t < max_steps):
        targets = policy.current_targets.copy() if conditioned else None
        stepped, before = active.copy(), observations.copy()
        actions = policy.act(observations, active) if conditioned else policy.act(observations)
        rewards = np.zeros(total)
        terminated, truncated = np.zeros(total, dtype=bool), np.zeros(total, dtype=bool)
        for k in map(int, np.flatnonzero(active)):
            obs, reward, terminated[k], truncated[k], _ = envs[k].step(actions[k])
            observations[k] = obs
            rewards[k] = float(reward)
            if terminated[k] or truncated[k]:
                active[k] = False
        policy.observe(rewards)
        yield LockstepStep(
            t, before, actions, rewards, terminated, truncated, stepped, observations, targets
        )
        t += 1


def evaluate(
    agent: EvaluatedAgent,
    target_return: float,
    episodes: int = 10,
    seed: int = 0,
    double_check: DoubleCheckConfig | None = None,
    progress: bool = False,
) -> EvalResult:
    """``episodes`` evaluation episodes aiming at ``target_return`` (env ``i`` seeded
    ``seed + i``), stepped in lockstep with one model call per step."""
    return evaluate_targets(agent, [target_return], episodes, seed, double_check, progress)[0]


def evaluate_targets(
    agent: EvaluatedAgent,
    target_returns: Sequence[float],
    episodes: int = 10,
    seed: int = 0,
    double_check: DoubleCheckConfig | None = None,
    progress: bool = False,
) -> list[EvalResult]:
    """:func:`evaluate` for several targets at once: all ``len(targets) × episodes``
    episodes run in one lockstep batch (one model call per step for all of them), each
    target's episodes seeded as :func:`evaluate` seeds them. One result per target."""
    task = agent.task
    config = double_check or DoubleCheckConfig()
    targets = [float(t) for t in target_returns]
    total = len(targets) * episodes
    envs = [make_env(task) for _ in range(total)]
    observations = np.stack([env.reset(seed=seed + i % episodes)[0] for i, env in enumerate(envs)])
    for i, env in enumerate(envs):
        env.action_space.seed(seed + i % episodes)
    policy = agent.batched_policy(np.repeat(targets, episodes), config, seed)
    returns = np.zeros(total)
    discounted = np.zeros(total)  # Σ γ^t r_t: the units of the target return token
    lengths = np.zeros(total, dtype=np.int64)
    discount = agent.config.discount
    started = time.perf_counter()
    bar = None
    if progress:
        from tqdm.auto import tqdm

        label = f"R={targets[0]:g}" if len(targets) == 1 else f"{len(targets)} targets"
        bar = tqdm(total=task.max_episode_steps, desc=f"eval {label}", unit="step")
    for step in lockstep(policy, envs, observations):
        for k in np.flatnonzero(step.stepped):
            returns[k] += step.rewards[k]
            discounted[k] += discount ** int(lengths[k]) * step.rewards[k]
            lengths[k] += 1
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    for env in envs:
        env.close()
    if hasattr(policy, "close"):  # a policy served by another process
        policy.close()
    wall = time.perf_counter() - started
    reference = task.reference()
    results = []
    for index, target in enumerate(targets):
        part = slice(index * episodes, (index + 1) * episodes)
        results.append(
            _result(
                agent,
                policy,
                target,
                episodes,
                seed,
                returns[part],
                discounted[part],
                lengths[part],
                (wall, int(lengths.sum())),
                reference,
                len(targets),
            )
        )
    return results


def return_token_record(normalization: Normalization, discount: float) -> dict[str, Any]:
    """How the return token was defined and bounded, for result files: ``R_t`` is the
    γ-discounted return-to-go, updated ``R ← (R − r)/γ``; the model is fed ``token``
    (R itself, or the average token), kept in ``[low, max(high, target)]``
    (``bounded`` false: a run from before 0.2)."""
    low, high = normalization.return_token_min, normalization.return_token_max
    horizon = normalization.return_token_horizon
    return {
        "discount": discount,
        "update": "R <- (R - r) / discount",
        "token": "R" if horizon is None else f"R * {horizon} / ({horizon} - t) (average)",
        "bounded": low is not None and high is not None,
        "low": low,
        "high": high,
    }


def _result(
    agent: EvaluatedAgent,
    policy: Any,
    target_return: float,
    episodes: int,
    seed: int,
    returns: np.ndarray,
    discounted: np.ndarray,
    lengths: np.ndarray,
    timing: tuple[float, int],
    reference: Any,
    batched_targets: int,
) -> EvalResult:
    wall, batch_steps = timing
    task = agent.task
    normalized = reference.normalize(returns)
    payload = {
        "task": task.name,
        "target_return": target_return,
        "episodes": episodes,
        "seed": seed,
        "returns": returns.tolist(),
        "discounted_returns": discounted.tolist(),
        "discount": agent.config.discount,
        # (None for a policy that is not return-conditioned: the d3rlpy baselines)
        "return_token": return_token_record(agent.normalization, agent.config.discount)
        if isinstance(policy, ReturnConditionedHistory)
        else None,
        "lengths": lengths.tolist(),
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "discounted_return_mean": float(discounted.mean()),
        "discounted_return_std": float(discounted.std()),
        "normalized_mean": float(normalized.mean()),
        "normalized_std": float(normalized.std()),
        "reference": {
            "kind": task.default_reference,
            "min": reference.min_score,
            "max": reference.max_score,
            "source": reference.source,
        },
        "label": agent.dataset_record.get("label") or "",
        "method": agent.config.method,
        "double_check": policy.settings() if isinstance(policy, ReturnConditionedHistory) else None,
        "dataset": {k: agent.dataset_record.get(k) for k in ("spec", "source", "content_hash")},
        "checkpoint": str(agent.checkpoint),
        "config": agent.config.to_dict(),
        "code_version": code_version(),
        "batched_targets": batched_targets,
        "wall_s": round(wall, 2),  # of the whole batch when several targets ran together
        "env_steps_per_s": round(batch_steps / max(wall, 1e-9), 1),
    }
    if payload["label"] == LOCAL_LABEL:
        payload["note"] = "scores on locally built data: comparable inside doctor-rl only"
    return EvalResult(target_return, returns, discounted, lengths, normalized, payload)
