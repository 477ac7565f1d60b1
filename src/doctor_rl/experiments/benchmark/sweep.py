"""A sweep of cells: the dataset checks, the executors (local or Ray), the record of
every command that ran in a folder."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import TYPE_CHECKING, Any

from doctor_rl.core.files import (
    update_json,
)
from doctor_rl.data.validate import DatasetError
from doctor_rl.experiments.benchmark.cells import (
    Cell,
    Executor,
    claim_and_run,
    finished_cell,
    plan_cells,
    read_cell,
    run_cell,
)
from doctor_rl.experiments.benchmark.report import hashes_by_task, report, where_trained

if TYPE_CHECKING:
    pass


def _dataset_spec(cell: Cell) -> str:
    from doctor_rl.methods import preset

    config = preset(cell.preset, task=cell.task, seed=cell.seed, **cell.overrides)
    return config.dataset or config.task


def check_datasets(cells: Sequence[Cell], out: Path) -> None:
    """Refuse a sweep whose data differ from the data ``out``'s finished cells of the
    same task were trained on (e.g. a dataset rebuilt on another machine, or replaced):
    its rows would average seeds over different datasets. Each task's data are loaded
    once, and only when some of its cells are still to run and others are finished.
    A sweep runs it through :func:`check_datasets_on`, where its cells run."""
    from doctor_rl.data.loaders import load as load_dataset
    from doctor_rl.data.loaders import resolve_source

    for cell in cells:  # the data of every cell still to run is here (cheap: nothing loaded)
        if not finished_cell(cell, out):
            resolve_source(_dataset_spec(cell), cell.task)
    paths = sorted((out / "cells").glob("*.json"))
    finished = hashes_by_task(paths, [read_cell(p) for p in paths])
    checked: set[str] = set()
    for cell in cells:
        if cell.task in checked or cell.task not in finished or finished_cell(cell, out):
            continue
        checked.add(cell.task)
        spec = _dataset_spec(cell)
        dataset = load_dataset(spec, task=cell.task)
        current = dataset.content_hash()
        recorded = finished[cell.task]
        if current not in recorded or len(recorded) > 1:
            why = _why_rebuilt_differs(cell.task, recorded, dataset.metadata)
            raise DatasetError(
                spec,
                f"content hash {current[:12]}… differs from the data {out}/cells holds "
                f"for {cell.task} ({where_trained(recorded)}){why}; "
                "rebuild the same data, or sweep into a new folder",
                field="content_hash",
            )


def _why_rebuilt_differs(
    task: str, cell_hashes: dict[str, list[str]], metadata: dict[str, Any]
) -> str:
    """When the cells' data is a recorded build: which package of this dataset's build
    differs from the recorded versions (", built with mujoco 4.1.0 (recorded: 4.0.1)")."""
    from doctor_rl.data.recorded import describe, differing, host_can_differ, recorded_for_hash

    built_with = metadata.get("doctor_rl", {}).get("package_versions")
    for content_hash in cell_hashes:
        build = recorded_for_hash(task, content_hash)
        if build is None or not isinstance(built_with, dict):
            continue
        diff = differing(built_with, build)
        if diff:
            return (
                f"; the cells' data is the recorded build, and this dataset was built with "
                f"{describe(diff, '')}"
            )
        cpu = metadata.get("doctor_rl", {}).get("host_cpu")
        if cpu and host_can_differ(task):  # same versions, other bytes: the host
            return (
                "; the cells' data is the recorded build, and this dataset was built with "
                f"the recorded versions on {cpu}, most likely another kind of CPU than the "
                "recording host's (docs/datasets.md)"
            )
    return ""


@contextmanager
def _ray_session(address: str | None, progress: bool) -> Iterator[Any]:
    """Ray, started (and stopped at the end) here unless the caller already has it."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError("--executor ray needs `pip install doctor-rl[ray]`") from exc
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, include_dashboard=False, log_to_driver=progress)
    try:
        yield ray
    finally:
        if started_here:
            ray.shutdown()


def _executor_session(executor: Executor, address: str | None, progress: bool) -> Any:
    if executor == "local":
        return nullcontext()
    if executor != "ray":
        raise ValueError(f"executor must be local or ray, got {executor!r}")
    return _ray_session(address, progress)


def check_datasets_on(
    executor: Executor, cells: Sequence[Cell], out: Path, address: str | None = None
) -> None:
    """:func:`check_datasets` where the cells will run: in this process (``local``) or
    in one Ray task on the cluster, whose workers hold the datasets — the machine that
    drives a Ray sweep need not. A refusal raises the same DatasetError either way."""
    if executor == "local":
        check_datasets(cells, out)
        return
    with _executor_session(executor, address, False) as ray:  # refuses an unknown executor
        check = ray.remote(check_datasets).options(num_cpus=1)
        try:
            ray.get(check.remote(cells, out.resolve()))
        except ray.exceptions.RayTaskError as exc:
            raise exc.cause from None


def run_cells(
    cells: Sequence[Cell],
    out: Path,
    executor: Executor = "local",
    address: str | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    if executor == "local":
        # A cell another process is running (a second sweep into the same folder) is
        # left for the end, then waited for: two local sweeps share the work.
        results: dict[int, dict[str, Any]] = {}
        deferred = []
        for index, cell in enumerate(cells):
            if progress:
                print(f"[{index + 1}/{len(cells)}] {cell.name}", flush=True)
            result = claim_and_run(cell, out, progress, wait=False)
            if result is None:
                if progress:
                    print("  running in another process: left for the end", flush=True)
                deferred.append(index)
            else:
                results[index] = result
        for index in deferred:
            if progress:
                print(f"[{index + 1}/{len(cells)}] {cells[index].name}: waiting", flush=True)
            results[index] = run_cell(cells[index], out, progress=progress)
        return [results[index] for index in range(len(cells))]
    with _executor_session(executor, address, progress) as ray:
        remote = ray.remote(run_cell)
        tasks = []
        for cell in cells:
            gpus = 1 if str(cell.overrides.get("device", "cpu")).startswith("cuda") else 0
            task = remote.options(num_cpus=1, num_gpus=gpus)
            tasks.append(task.remote(cell, out.resolve(), False))
        gathered: list[dict[str, Any]] = ray.get(tasks)
    return gathered


def run_benchmark(
    tasks: Sequence[str],
    methods: Sequence[str],
    seeds: Sequence[int],
    out: Path,
    *,
    preset_name: str = "cpu",
    episodes: int = 10,
    num_candidates: int = 64,
    executor: Executor = "local",
    address: str | None = None,
    progress: bool = True,
    command: str = "",
    eval_every: int | None = None,
    **overrides: Any,
) -> dict[str, Any]:
    if executor == "ray" and "threads" not in overrides:
        overrides["threads"] = 1  # one CPU per Ray task
    cells = plan_cells(
        tasks,
        methods,
        seeds,
        preset=preset_name,
        episodes=episodes,
        num_candidates=num_candidates,
        overrides=dict(overrides),
        eval_every=eval_every,
    )
    out.mkdir(parents=True, exist_ok=True)
    with _executor_session(executor, address, progress):  # one Ray session for both
        check_datasets_on(executor, cells, out, address)  # before anything is recorded or trained
        return _run_recorded(cells, out, executor, address, progress, command)


def _run_recorded(
    cells: Sequence[Cell],
    out: Path,
    executor: Executor,
    address: str | None,
    progress: bool,
    command: str,
) -> dict[str, Any]:
    started = time.perf_counter()
    # The command is recorded when it starts (wall_s None until it finishes), so a
    # sweep that is stopped on the way still says what ran.
    # Another sweep may write the same folder's commands.json: each update rereads it
    # under a lock, and this sweep's entry is found again by its id.
    runs = out / "commands.json"
    entry_id = f"{os.getpid()}-{time.time_ns()}"
    entry = {
        "id": entry_id,
        "command": command,
        "wall_s": None,
        "cells": len(cells),
        "planned": [cell.name for cell in cells],  # what the report lists as missing
    }
    update_json(runs, lambda payload: payload.setdefault("commands", []).append(entry))
    run_cells(cells, out, executor, address, progress)
    wall = round(time.perf_counter() - started, 1)

    def finish(payload: dict[str, Any]) -> None:
        for recorded in payload.setdefault("commands", []):
            if recorded.get("id") == entry_id:
                recorded["wall_s"] = wall

    update_json(runs, finish)
    return report(out)
