"""``doctor-rl data build``: run a task's recipe and write it as a Minari dataset."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from doctor_rl.data import minari_io
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.provenance import code_version, package_versions
from doctor_rl.tasks import LOCAL_LABEL, get_task


@dataclass(frozen=True)
class BuildResult:
    dataset_id: str
    path: Path
    dataset: EpisodeDataset
    metadata: dict[str, Any]
    build_seconds: float


def build_dataset(
    task_name: str,
    steps: int | None = None,
    seed: int = 0,
    *,
    overwrite: bool = False,
    progress: bool = True,
    dataset_id: str | None = None,
) -> BuildResult:
    """Build the task's dataset by its recipe and write it to the user's Minari folder
    (as ``doctor-rl/<task>-v0`` unless ``dataset_id`` says otherwise)."""
    task = get_task(task_name)
    if task.family != "maze2d":
        raise NotImplementedError(
            f"no local recipe for {task_name} yet: only Maze2D datasets can be built "
            "(locomotion builds are planned; Adroit data must be loaded from Minari or D4RL)"
        )
    dataset_id = dataset_id or task.local_dataset_id
    if minari_io.is_local(dataset_id) and not overwrite:
        raise FileExistsError(
            f"{dataset_id} already exists at {minari_io.dataset_path(dataset_id)}; "
            "pass --force to rebuild it"
        )
    from doctor_rl.data.maze2d import build_maze2d

    started = time.perf_counter()
    dataset = build_maze2d(task_name, steps=steps, seed=seed, progress=progress)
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
        "build_seconds": round(build_seconds, 2),
    }
    path = minari_io.write_minari_dataset(
        dataset,
        dataset_id,
        metadata,
        description=(
            f"{LOCAL_LABEL} {task.name}: D4RL's Maze2D recipe (waypoint controller, "
            f"action noise σ={metadata['recipe']['action_noise_std']}) on {task.env_id}, "
            f"{dataset.num_steps} steps, seed {seed}. Built by doctor-rl."
        ),
        ref_scores=(reference.min_score, reference.max_score),
        overwrite=overwrite,
    )
    return BuildResult(dataset_id, path, dataset, metadata, build_seconds)
