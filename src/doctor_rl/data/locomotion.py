"""D4RL's locomotion recipes, rebuilt on Gymnasium's v5 MuJoCo robots.

D4RL's definitions (DATA.md), with the behaviour agent of
:mod:`doctor_rl.data.behaviour`:

- ``random``: a uniform random policy;
- ``medium``: the first saved policy whose evaluation return reaches a third of the
  expert's (:meth:`BehaviourTrainer.choose_medium`);
- ``medium-replay``: every transition the learner collected up to and including that
  checkpoint's chunk (its size is set by the training, not by ``--steps``);
- ``expert``: the best saved policy by evaluation return (D4RL: the final one; PPO's
  final policy is not reliably its best);
- ``medium-expert``: the ``medium`` dataset followed by the ``expert`` one;
- ``short-replay`` (not D4RL's): every transition of a short behaviour run of
  :data:`SHORT_REPLAY_STEPS` env steps (its own behaviour folder), from random to good
  behaviour — the medium-replay recipe at a small scale, for the README's main job.

Policies act stochastically (actions sampled from the policy, as D4RL's SAC
policies did and as their evaluation return is measured). Episodes end by the
robot falling (a termination) or by Gymnasium's 1000-step limit (a truncation); the
last episode is cut at the step budget and stored as truncated.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from doctor_rl.data.behaviour import (
    BEHAVIOUR_RECIPES,
    TRAIN_STEPS_PER_SECOND,
    BehaviourTrainer,
    StepBuffer,
    episode_from_steps,
    new_step_buffer,
)
from doctor_rl.data.dataset import Episode, EpisodeDataset
from doctor_rl.tasks import LOCAL_LABEL, Task, get_task

KINDS = ("random", "medium", "medium-replay", "expert", "medium-expert", "short-replay")
# Env steps of the behaviour run whose whole replay is ``short-replay``: Hopper's PPO
# reaches an evaluation return of ≈ 1400 by then (4 chunks, ≈ 80 s on 2 cores), so its
# episodes span ≈ 3 to ≈ 2200.
SHORT_REPLAY_STEPS = {"hopper": 4 * 40_960}
COLLECT_STEPS_PER_SECOND = 5000.0  # measured on the 2-core machine (DATA.md)
COLLECT_ENVS = 16
# Seed streams of the collections, so that no two datasets share environment seeds.
_STREAM = {"medium": 1, "expert": 2, "random": 3}

ActBatch = Callable[[np.ndarray], np.ndarray]


def split_task(task: Task) -> tuple[str, str]:
    robot, _, kind = task.name.partition("-")
    if task.family != "locomotion" or kind not in KINDS:
        raise ValueError(f"{task.name} is not a locomotion task")
    return robot, kind


def collect(
    act: ActBatch | None,
    env_id: str,
    steps: int,
    seed: int,
    *,
    num_envs: int = COLLECT_ENVS,
    progress: str | None = None,
) -> list[Episode]:
    """Exactly ``steps`` transitions from ``num_envs`` environments stepped in lockstep.

    ``act(obs_batch)`` gives one action per env; ``None`` means uniform random
    actions (each env's action space seeded). Env ``i`` is reset first with seed
    ``seed · 1000 + i`` and then continues its own random stream. Episodes are kept in
    the order they finish; the last one is cut at ``steps`` and marked truncated."""
    import gymnasium as gym

    envs = [gym.make(env_id) for _ in range(num_envs)]
    for i, env in enumerate(envs):
        env.action_space.seed(seed * 1000 + i)
    obs = np.stack([env.reset(seed=seed * 1000 + i)[0] for i, env in enumerate(envs)]).astype(
        np.float32
    )
    running: list[StepBuffer] = [new_step_buffer() for _ in envs]
    episodes: list[Episode] = []
    total = 0
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps, desc=progress, unit="step", unit_scale=True, mininterval=0.5)
    try:
        while total < steps:
            if act is None:
                actions = np.stack([env.action_space.sample() for env in envs])
            else:
                actions = act(obs)
            for i, env in enumerate(envs):
                action = np.asarray(actions[i], dtype=np.float32)
                next_obs, reward, terminated, truncated, _ = env.step(action)
                buffer = running[i]
                buffer["obs"].append(obs[i].copy())
                buffer["act"].append(action)
                buffer["rew"].append(float(reward))
                if terminated or truncated:
                    episode = episode_from_steps(buffer, next_obs, terminated=bool(terminated))
                    kept = min(len(episode), steps - total)
                    if kept:
                        episodes.append(_cut(episode, kept))
                        total += kept
                        if bar is not None:
                            bar.update(kept)
                    running[i] = new_step_buffer()
                    next_obs, _ = env.reset()
                obs[i] = next_obs
    finally:
        if bar is not None:
            bar.close()
        for env in envs:
            env.close()
    return episodes


def _cut(episode: Episode, length: int) -> Episode:
    """The first ``length`` steps; a cut episode ends truncated."""
    if length == len(episode):
        return episode
    truncations = np.zeros(length, dtype=np.bool_)
    truncations[-1] = True
    return Episode(
        observations=episode.observations[:length],
        actions=episode.actions[:length],
        rewards=episode.rewards[:length],
        terminations=np.zeros(length, dtype=np.bool_),
        truncations=truncations,
        final_observation=episode.observations[length],
    )


def estimated_seconds(trainer: BehaviourTrainer, steps: int) -> float:
    """Rough wall time of a build: the chunks left at this run's own measured pace (its
    checkpoints' ``chunk_seconds``), or at the project machine's pace before the first
    chunk, plus the collection."""
    recipe = trainer.recipe
    evaluations = trainer.evaluations()
    chunks_left = max(0, recipe.num_chunks - len(evaluations))
    if evaluations:
        per_chunk = sum(e["chunk_seconds"] for e in evaluations) / len(evaluations)
    else:
        per_chunk = recipe.checkpoint_every / TRAIN_STEPS_PER_SECOND[recipe.algorithm]
    return chunks_left * per_chunk + steps / COLLECT_STEPS_PER_SECOND


def build_locomotion(
    task_name: str,
    steps: int | None = None,
    seed: int = 0,
    *,
    progress: bool = True,
    trainer: BehaviourTrainer | None = None,
    log: Callable[[str], None] | None = None,
    datasets: dict[str, EpisodeDataset] | None = None,
) -> EpisodeDataset:
    """Build one locomotion dataset (training or resuming the behaviour agent first,
    unless the kind is ``random``); ``trainer`` defaults to the robot's full recipe.

    ``datasets`` may hold already built ``medium`` / ``expert`` datasets of the same
    robot and seed, which ``medium-expert`` then reuses instead of collecting again."""
    task = get_task(task_name)
    robot, kind = split_task(task)
    size = steps or task.default_build_steps or 1_000_000
    say = log or (lambda message: None)
    base: dict[str, Any] = {
        "name": f"d4rl-locomotion-{kind}",
        "env_id": task.env_id,
        "kind": kind,
        "seed": seed,
        "steps_requested": size,
        "label": LOCAL_LABEL,
    }
    if kind == "random":
        say(f"{task.name}: {size} random steps (≈ {size / COLLECT_STEPS_PER_SECOND:.0f} s)")
        episodes = collect(
            None, task.env_id, size, seed * 100 + _STREAM["random"], progress=_desc(task, progress)
        )
        return EpisodeDataset.from_episodes(
            episodes, source=task.name, metadata={"recipe": {**base, "policy": "uniform random"}}
        )

    if kind == "short-replay":
        if steps is not None:
            raise ValueError(
                "short-replay's size is its behaviour run's (all of it): --steps does not "
                "apply (--policy-steps sets the run's length)"
            )
        if trainer is None:
            raise ValueError("short-replay is built by doctor_rl.data.build (its own run)")
        return _short_replay(task, trainer, base, say)
    trainer = trainer or BehaviourTrainer(BEHAVIOUR_RECIPES[robot], seed, progress=progress)
    recipe = trainer.recipe
    if not trainer.finished:
        estimate = estimated_seconds(trainer, 0 if kind == "medium-replay" else size)
        say(
            f"{task.name}: training the {robot} behaviour agent ({recipe.algorithm}, "
            f"{recipe.num_chunks * recipe.checkpoint_every} env steps, checkpoints in "
            f"{trainer.folder}); expected ≈ {estimate / 60:.0f} min; "
            "re-run the same command to resume if interrupted"
        )
        trainer.train()
    medium_chunk, expert_chunk = trainer.choose_medium()
    evaluations = trainer.evaluations()
    expert_return = evaluations[expert_chunk]["return_mean"]
    base["behaviour"] = {
        "folder": str(trainer.folder),
        "recipe": recipe.to_json(),
        "expert_chunk": expert_chunk,
        "expert_return": expert_return,
        "medium_chunk": medium_chunk,
        "medium_return": evaluations[medium_chunk]["return_mean"],
        "medium_rule": "first checkpoint whose evaluation return ≥ 1/3 of the expert's",
        "expert_rule": "the saved policy with the best evaluation return",
        "final_chunk": len(evaluations) - 1,
        "final_return": evaluations[-1]["return_mean"],
        "evaluations": evaluations,
    }
    if kind == "medium-replay":
        if steps is not None:
            raise ValueError(
                "medium-replay's size is the learner's data up to the medium policy: "
                "--steps does not apply (shrink the behaviour training instead)"
            )
        episodes = trainer.learner_data(medium_chunk)
        say(
            f"{task.name}: the learner's {sum(len(e) for e in episodes)} steps "
            f"of chunks 0…{medium_chunk}"
        )
        metadata = {
            "recipe": {**base, "chunks": list(range(medium_chunk + 1)), "policy": "the learner"}
        }
        return EpisodeDataset.from_episodes(episodes, source=task.name, metadata=metadata)
    if kind == "medium-expert":
        halves = []
        for part in ("medium", "expert"):
            known = (datasets or {}).get(part)
            if known is None:
                known = build_locomotion(
                    f"{robot}-{part}",
                    steps=size // 2,
                    seed=seed,
                    progress=progress,
                    trainer=trainer,
                    log=log,
                )
            halves.append(known)
        merged = EpisodeDataset.concatenate(halves)
        parts = [h.metadata.get("recipe", {}) for h in halves]
        return EpisodeDataset.from_episodes(
            merged.episodes(),
            source=task.name,
            metadata={"recipe": {**base, "parts": parts, "policy": "medium then expert"}},
        )
    chunk = medium_chunk if kind == "medium" else expert_chunk
    policy = trainer.policy(chunk)
    say(
        f"{task.name}: {size} steps of the chunk-{chunk} policy "
        f"(evaluation return {policy.eval_return_mean:.0f}; "
        f"≈ {size / COLLECT_STEPS_PER_SECOND:.0f} s)"
    )
    import torch

    with torch.random.fork_rng():
        torch.manual_seed(seed * 100 + _STREAM[kind])
        episodes = collect(
            policy.act,
            task.env_id,
            size,
            seed * 100 + _STREAM[kind],
            progress=_desc(task, progress),
        )
    metadata = {"recipe": {**base, "policy": policy.describe()}}
    return EpisodeDataset.from_episodes(episodes, source=task.name, metadata=metadata)


def _short_replay(
    task: Task, trainer: BehaviourTrainer, base: dict[str, Any], say: Callable[[str], None]
) -> EpisodeDataset:
    recipe = trainer.recipe
    if not trainer.finished:
        say(
            f"{task.name}: a short {recipe.algorithm.upper()} run of "
            f"{recipe.num_chunks * recipe.checkpoint_every} env steps (checkpoints in "
            f"{trainer.folder}); every transition it collects is the dataset"
        )
        trainer.train()
    last = recipe.num_chunks - 1
    episodes = trainer.learner_data(last)
    base["behaviour"] = {
        "folder": str(trainer.folder),
        "recipe": recipe.to_json(),
        "evaluations": trainer.evaluations(),
    }
    metadata = {"recipe": {**base, "chunks": list(range(last + 1)), "policy": "the learner"}}
    return EpisodeDataset.from_episodes(episodes, source=task.name, metadata=metadata)


def _desc(task: Task, progress: bool) -> str | None:
    return f"collect {task.name}" if progress else None
