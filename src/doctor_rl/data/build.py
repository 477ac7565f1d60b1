"""``doctor-rl data build``: run a task's recipe and write it as a Minari dataset."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from doctor_rl.core.provenance import code_version, host_cpu, package_versions
from doctor_rl.data import minari_io
from doctor_rl.data.behaviour import BEHAVIOUR_RECIPES, BehaviourTrainer, behaviour_dir
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.portable import (
    BUILD_MODES,
    BuildMode,
    build_in_child,
    current_mode,
    in_portable_process,
)
from doctor_rl.tasks import LOCAL_LABEL, Task, get_task


@dataclass(frozen=True)
class BuildResult:
    dataset_id: str
    path: Path
    dataset: EpisodeDataset
    metadata: dict[str, Any]
    build_seconds: float


def has_local_recipe(task: Task) -> bool:
    """Whether :func:`build_dataset` can make the task's data here (Adroit's cloned data
    needs human demonstrations that no package ships)."""
    return task.family != "adroit"


def build_dataset(
    task_name: str,
    steps: int | None = None,
    seed: int = 0,
    *,
    overwrite: bool = False,
    progress: bool = True,
    dataset_id: str | None = None,
    policy_steps: int | None = None,
    checkpoint_every: int | None = None,
    log: Callable[[str], None] | None = None,
    mode: BuildMode = "portable",
) -> BuildResult:
    """Build the task's dataset by its recipe and write it to the user's Minari folder
    (as ``doctor-rl/<task>-v0`` unless ``dataset_id`` says otherwise).

    Locomotion builds train (or resume) the robot's behaviour agent first;
    ``policy_steps`` / ``checkpoint_every`` shrink its budget for quick runs (the
    behaviour folder then gets its own name, so a quick run never mixes with a full one).

    ``mode="portable"`` (the default) builds in a child process with the CPU's numeric
    code paths pinned (:mod:`doctor_rl.data.portable`: the same bytes on any x86-64
    host); its progress and ``log`` lines go to stderr. ``"native"`` builds here, with
    this CPU's fastest paths.
    """
    if mode not in BUILD_MODES:
        raise ValueError(f"mode must be one of {', '.join(BUILD_MODES)}, got {mode!r}")
    task = get_task(task_name)
    if not has_local_recipe(task):
        raise NotImplementedError(
            f"no local recipe for {task_name}: Adroit's cloned data needs human "
            "demonstrations that no package ships; load Minari's D4RL/*/cloned-v2 or a D4RL HDF5"
        )
    dataset_id = dataset_id or task.local_dataset_id
    if minari_io.is_local(dataset_id) and not overwrite:
        raise FileExistsError(
            f"{dataset_id} already exists at {minari_io.dataset_path(dataset_id)}; "
            "pass --force to rebuild it"
        )
    if mode == "portable" and not in_portable_process():
        return _build_portable(
            task_name,
            dataset_id,
            {
                "steps": steps,
                "seed": seed,
                "overwrite": overwrite,
                "progress": progress,
                "policy_steps": policy_steps,
                "checkpoint_every": checkpoint_every,
            },
        )
    build_mode = current_mode()
    started = time.perf_counter()
    if task.family == "maze2d":
        from doctor_rl.data.maze2d import build_maze2d

        dataset = build_maze2d(task_name, steps=steps, seed=seed, progress=progress)
        description = (
            f"{LOCAL_LABEL} {task.name}: D4RL's Maze2D recipe (waypoint controller, "
            f"action noise σ={dataset.metadata['recipe']['action_noise_std']}) on "
            f"{task.env_id}, {dataset.num_steps} steps, seed {seed}. Built by doctor-rl."
        )
    else:
        dataset, description = _build_locomotion(
            task, steps, seed, progress, policy_steps, checkpoint_every, log
        )
    build_seconds = time.perf_counter() - started
    reference = task.reference()
    metadata: dict[str, Any] = {
        **dataset.metadata,
        "task": task.name,
        "label": LOCAL_LABEL,
        "content_hash": dataset.content_hash(),
        "return_stats": dataset.return_stats(),
        "reference_scores": {
            "kind": task.default_reference,
            "min": reference.min_score,
            "max": reference.max_score,
            "source": reference.source,
        },
        "code_version": code_version(),
        "package_versions": package_versions(),
        "host_cpu": host_cpu(),
        "build_mode": build_mode,
        "build_seconds": round(build_seconds, 2),
    }
    path = minari_io.write_minari_dataset(
        dataset,
        dataset_id,
        metadata,
        description=description,
        ref_scores=(reference.min_score, reference.max_score),
        overwrite=overwrite,
    )
    return BuildResult(dataset_id, path, dataset, metadata, build_seconds)


def _build_portable(task_name: str, dataset_id: str, arguments: dict[str, Any]) -> BuildResult:
    """:func:`build_dataset` in a pinned child process, read back from the Minari folder."""
    from doctor_rl.data.loaders import load_minari

    started = time.perf_counter()
    build_in_child({"task_name": task_name, "dataset_id": dataset_id, **arguments})
    dataset = load_minari(dataset_id)
    return BuildResult(
        dataset_id,
        minari_io.dataset_path(dataset_id),
        dataset,
        dataset.metadata["doctor_rl"],
        time.perf_counter() - started,
    )


def behaviour_trainer(
    robot: str,
    seed: int,
    policy_steps: int | None = None,
    checkpoint_every: int | None = None,
    progress: bool = True,
) -> BehaviourTrainer:
    """The behaviour agent a locomotion build uses; a reduced budget gets its own folder."""
    recipe = BEHAVIOUR_RECIPES[robot]
    folder = behaviour_dir(robot, seed)
    if policy_steps is not None or checkpoint_every is not None:
        recipe = recipe.with_budget(policy_steps, checkpoint_every)
        folder = folder.with_name(
            f"{folder.name}-budget{recipe.total_timesteps}-every{recipe.checkpoint_every}"
        )
    return BehaviourTrainer(recipe, seed, folder, progress=progress)


def _build_locomotion(
    task: Task,
    steps: int | None,
    seed: int,
    progress: bool,
    policy_steps: int | None,
    checkpoint_every: int | None,
    log: Callable[[str], None] | None,
) -> tuple[EpisodeDataset, str]:
    from doctor_rl.data.locomotion import build_locomotion, split_task

    robot, kind = split_task(task)
    trainer = None
    if kind == "short-replay":
        from doctor_rl.data.locomotion import SHORT_REPLAY_STEPS

        steps_of_run = policy_steps or SHORT_REPLAY_STEPS[robot]
        trainer = behaviour_trainer(robot, seed, steps_of_run, checkpoint_every, progress)
    elif kind != "random":
        trainer = behaviour_trainer(robot, seed, policy_steps, checkpoint_every, progress)
    if trainer is not None:
        trainer.check_folder()  # a finished agent too: its mode must be this build's
    parts: dict[str, EpisodeDataset] = {}
    if kind == "medium-expert":
        assert trainer is not None
        size = steps or task.default_build_steps or 2_000_000
        for part in ("medium", "expert"):
            parts[part] = _local_part(
                f"{robot}-{part}",
                size // 2,
                seed,
                trainer,
                progress,
                log,
                policy_steps,
                checkpoint_every,
            )
    dataset = build_locomotion(
        task.name,
        steps,
        seed,
        progress=progress,
        trainer=trainer,
        log=log,
        datasets=parts,
    )
    recipe = dataset.metadata["recipe"]
    policy = recipe.get("policy")
    who = policy if isinstance(policy, str) else f"a {policy['algorithm'].upper()} policy "
    if isinstance(policy, dict):
        who += f"(evaluation return {policy['eval_return_mean']:.0f})"
    recipe_name = (
        "the medium-replay recipe at a small scale (a short run's whole replay)"
        if kind == "short-replay"
        else f"D4RL's {kind} recipe"
    )
    description = (
        f"{LOCAL_LABEL} {task.name}: {recipe_name} on {task.env_id} with "
        f"Stable-Baselines3 behaviour policies; {who}; {dataset.num_steps} steps, seed {seed}. "
        "Built by doctor-rl."
    )
    return dataset, description


def _local_part(
    name: str,
    steps: int,
    seed: int,
    trainer: BehaviourTrainer,
    progress: bool,
    log: Callable[[str], None] | None,
    policy_steps: int | None,
    checkpoint_every: int | None,
) -> EpisodeDataset:
    """medium-expert's halves: the local medium / expert dataset when it was built from
    the same behaviour folder, seed and size; otherwise built (and written) now."""
    from doctor_rl.data.loaders import load_minari

    part = get_task(name)
    if minari_io.is_local(part.local_dataset_id):
        found = load_minari(part.local_dataset_id)
        recipe = found.metadata.get("doctor_rl", {}).get("recipe", {})
        same = (
            recipe.get("seed") == seed
            and recipe.get("behaviour", {}).get("folder") == str(trainer.folder)
            and found.num_steps == steps
        )
        if same:
            return EpisodeDataset.from_episodes(
                found.episodes(), source=name, metadata={"recipe": recipe}
            )
        from doctor_rl.data.locomotion import build_locomotion

        # A differently made local dataset is left alone; collect this half in memory.
        return build_locomotion(name, steps, seed, progress=progress, trainer=trainer, log=log)
    result = build_dataset(
        name,
        steps,
        seed,
        progress=progress,
        policy_steps=policy_steps,
        checkpoint_every=checkpoint_every,
        log=log,
    )
    return EpisodeDataset.from_episodes(
        result.dataset.episodes(), source=name, metadata={"recipe": result.metadata["recipe"]}
    )
