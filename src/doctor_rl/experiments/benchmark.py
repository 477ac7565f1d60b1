"""The benchmark harness (paper Tables 1 / 3; METHOD.md §7–8, E1).

Every (task, method, seed) *cell* is trained and then evaluated: each saved checkpoint
is evaluated with the same protocol (10 episodes seeded 0…9, target = the training
data's max return in the run's return-token units; Doctor with the double check in
alignment mode, MTM with its single return token, DT with its own evaluation), and the
cell's result — every checkpoint's score, the last and the best checkpoint, the
dataset hash, config, seed, code version, wall times, the machine — is written to
``out/cells/<task>__<method>__s<seed>.json``. A cell whose JSON exists is skipped; a
cell stopped mid-training resumes from its checkpoint, and checkpoint evaluations
already done are reused (``out/runs/<cell>/eval/bench_*.json``).

Cells run through an executor: ``local`` (sequential, in this process) or ``ray``
(each cell a Ray task with one CPU, or one GPU with ``device="cuda"``, on a local or
remote Ray cluster; the output folder must be shared with the workers).
:func:`report` rebuilds ``benchmark.md`` / ``benchmark.json`` from the cell JSONs.
"""

from __future__ import annotations

import json
import os
import platform
import textwrap
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from doctor_rl.data.validate import DatasetError
from doctor_rl.files import (
    atomic_path,
    held_elsewhere,
    locked,
    update_json,
    write_json,
    write_text_atomic,
)
from doctor_rl.provenance import code_version, package_versions
from doctor_rl.run_folder import read_dataset_record
from doctor_rl.tasks import LOCAL_LABEL, TASKS, get_task

if TYPE_CHECKING:
    from doctor_rl.double_check import DoubleCheckConfig

BENCHMARK_METHODS = ("doctor", "mtm", "dt", "iql", "cql", "td3bc", "bc")
Executor = Literal["local", "ray"]


@dataclass(frozen=True)
class Cell:
    task: str
    method: str
    seed: int
    preset: str = "cpu"
    episodes: int = 10  # evaluation episodes per checkpoint, seeded 0…episodes−1
    num_candidates: int = 64  # Doctor's N at evaluation
    overrides: dict[str, Any] = field(default_factory=dict)  # TrainConfig fields

    @property
    def name(self) -> str:
        return f"{self.task}__{self.method}__s{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def machine() -> dict[str, Any]:
    import torch

    info: dict[str, Any] = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "torch_threads": torch.get_num_threads(),
    }
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def _checkpoint_folders(run_dir: Path) -> list[Path]:
    return sorted(
        p for p in (run_dir / "checkpoints").glob("step_*") if (p / "state.json").is_file()
    )


def _train_ours(cell: Cell, run_dir: Path, progress: bool) -> tuple[Any, int | None, list[Path]]:
    from doctor_rl.checkpoint import latest_checkpoint
    from doctor_rl.config import preset
    from doctor_rl.train import train_or_reuse

    config = preset(
        cell.preset,
        task=cell.task,
        method=cell.method,  # type: ignore[arg-type]
        seed=cell.seed,
        # Every checkpoint is evaluated (the learning curves), and evaluated again when
        # the double-check config changes: a cell keeps them all.
        **{"keep_checkpoints": 0, **cell.overrides},
    )
    existing = latest_checkpoint(run_dir)
    resumed_from = int(existing.name.split("_")[1]) if existing is not None else None
    train_or_reuse(config, run_dir, progress=progress)
    return config, resumed_from, _checkpoint_folders(run_dir)


def _train_d3rlpy(cell: Cell, run_dir: Path) -> tuple[Any, None, list[Path]]:
    """d3rlpy baselines get the preset's step count and checkpoint interval."""
    from doctor_rl.baselines.d3rlpy_adapter import (
        BaselineConfig,
        checkpoints,
        final_checkpoint,
        train_d3rlpy,
    )
    from doctor_rl.config import preset
    from doctor_rl.data.loaders import load as load_dataset

    ours = preset(cell.preset, task=cell.task, seed=cell.seed, **cell.overrides)
    config = BaselineConfig(
        task=cell.task,
        method=cell.method,
        seed=cell.seed,
        steps=ours.steps,
        checkpoint_every=ours.checkpoint_every,
        dataset=ours.dataset,
        threads=ours.threads,
        device=ours.device,
    )
    if not final_checkpoint(config, run_dir).exists():  # (loading the data only when needed)
        dataset = load_dataset(config.dataset or config.task, task=config.task)
        train_d3rlpy(config, run_dir, dataset)
    return config, None, checkpoints(run_dir)


def _double_check(cell: Cell) -> DoubleCheckConfig | None:
    """The double check the cell's method acts through (Doctor, MTM); None: DT, d3rlpy."""
    from doctor_rl.double_check import DoubleCheckConfig
    from doctor_rl.methods import METHODS

    if cell.method not in METHODS or not METHODS[cell.method].double_check:
        return None
    return DoubleCheckConfig(num_candidates=cell.num_candidates, mode="alignment")


def _finished(cell: Cell, out: Path) -> dict[str, Any] | None:
    """The cell's result if it is finished and still valid, else None. A Doctor / MTM
    cell evaluated under another double-check config (e.g. the bf16 one of older
    versions) is not: it is evaluated again, its training reused."""
    path = out / "cells" / f"{cell.name}.json"
    if not path.exists():
        return None
    finished: dict[str, Any] = json.loads(path.read_text())
    check = _double_check(cell)
    if check is not None and finished.get("double_check") != check.to_dict():
        return None
    return finished


def cell_state(cell: Cell, out: Path) -> str:
    """Where a cell stands in ``out``, from its files alone: ``done`` (its result exists
    and is valid), ``started: …`` (checkpoints saved and evaluated so far) or ``to do``."""
    if _finished(cell, out) is not None:
        return "done"
    run_dir = out / "runs" / cell.name
    if held_elsewhere(run_dir):
        return "running in another process"
    saved = sorted((run_dir / "checkpoints").glob("step_*"))  # folders or .safetensors
    evaluated = len(list((run_dir / "eval").glob("bench_*.json")))
    if not saved and not evaluated:
        return "to do"
    last = int(saved[-1].stem.split("_")[1]) if saved else 0
    return f"started: {len(saved)} checkpoints (last step {last}), {evaluated} evaluated"


def plan_cells(
    tasks: Sequence[str], methods: Sequence[str], seeds: Sequence[int], **cell_fields: Any
) -> list[Cell]:
    """The cells of a sweep in the order they run. Seed-major: a sweep stopped early
    leaves whole seeds (every task and method)."""
    for method in methods:
        if method not in BENCHMARK_METHODS:
            raise ValueError(f"unknown method '{method}' ({', '.join(BENCHMARK_METHODS)})")
    for task in tasks:
        get_task(task)  # an unknown name is refused before any cell starts
    return [
        Cell(task, method, seed, **cell_fields)
        for seed in seeds
        for task in tasks
        for method in methods
    ]


def run_cell(cell: Cell, out: Path, progress: bool = False) -> dict[str, Any]:
    """Train (or resume) and evaluate one cell; returns (and writes) its result.

    Two processes sweeping one folder never run the same cell: a cell is claimed
    (``locked`` on ``out/runs/<cell>``) while it trains and is evaluated, and a cell
    claimed by another process is waited for — then its result is read back, or the
    cell is resumed if that process stopped."""
    result = _claim_and_run(cell, out, progress, wait=True)
    assert result is not None  # waited for the claim, so it ran (or was read back)
    return result


def _claim_and_run(cell: Cell, out: Path, progress: bool, wait: bool) -> dict[str, Any] | None:
    """:func:`run_cell`; with ``wait=False`` a cell claimed elsewhere is left: None."""
    if cell.method not in BENCHMARK_METHODS:
        raise ValueError(f"unknown method '{cell.method}' ({', '.join(BENCHMARK_METHODS)})")
    finished = _finished(cell, out)
    if finished is not None:
        return finished
    with locked(out / "runs" / cell.name, wait=wait) as claimed:
        if not claimed:
            return None
        return _train_and_evaluate(cell, out, progress)


def _train_and_evaluate(cell: Cell, out: Path, progress: bool) -> dict[str, Any]:
    from doctor_rl.agent import load
    from doctor_rl.baselines.d3rlpy_adapter import D3RLPY_METHODS, D3rlpyAgent
    from doctor_rl.evaluate import EvaluatedAgent, evaluate

    check = _double_check(cell)
    path = out / "cells" / f"{cell.name}.json"
    finished = _finished(cell, out)  # again: another process may have finished it
    if finished is not None:
        return finished
    run_dir = out / "runs" / cell.name
    started = time.perf_counter()
    external = cell.method in D3RLPY_METHODS
    if external:
        config, resumed_from, saved = _train_d3rlpy(cell, run_dir)
    else:
        config, resumed_from, saved = _train_ours(cell, run_dir, progress)
    train_wall = time.perf_counter() - started
    scores = []
    eval_started = time.perf_counter()
    for folder in saved:
        tag = f"N{cell.num_candidates}_ep{cell.episodes}"
        if check is not None and not check.bf16:
            tag += "_fp32"  # (older caches, without the tag, ran in bf16)
        cache = run_dir / "eval" / f"bench_{folder.stem}_{tag}.json"
        if cache.exists():
            payload = json.loads(cache.read_text())
        else:
            agent: EvaluatedAgent = D3rlpyAgent.load(folder) if external else load(folder)
            target = agent.normalization.dataset_return_max
            payload = evaluate(agent, target, cell.episodes, seed=0, double_check=check).payload
            cache.parent.mkdir(parents=True, exist_ok=True)
            write_json(cache, payload)
        scores.append(
            {
                "step": int(folder.stem.split("_")[1]),
                "target_return": payload["target_return"],
                "return_mean": payload["return_mean"],
                "return_std": payload["return_std"],
                "normalized_mean": payload["normalized_mean"],
                "normalized_std": payload["normalized_std"],
                "returns": payload["returns"],
            }
        )
    eval_wall = time.perf_counter() - eval_started
    dataset_record = read_dataset_record(run_dir)
    result = {
        "cell": cell.to_dict(),
        "run": str(run_dir),
        "config": config.to_dict(),
        "dataset": {k: dataset_record.get(k) for k in ("spec", "source", "content_hash", "label")},
        "double_check": check.to_dict() if check is not None else None,
        "checkpoints": scores,
        "last": scores[-1],
        "best": max(scores, key=lambda s: s["normalized_mean"]),
        "resumed_from_step": resumed_from,
        "train_wall_s": round(train_wall, 1),
        "run_train_wall_s": _summary_wall(run_dir),  # the run's, if this call reused it
        "eval_wall_s": round(eval_wall, 1),
        "reference": payload["reference"],
        "return_token": payload.get("return_token"),
        "code_version": code_version(),
        "package_versions": package_versions(),
        "machine": machine(),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, result)
    written: dict[str, Any] = json.loads(path.read_text())  # as a later call reads it back
    return written


def _dataset_spec(cell: Cell) -> str:
    from doctor_rl.config import preset

    config = preset(cell.preset, task=cell.task, seed=cell.seed, **cell.overrides)
    return config.dataset or config.task


def _hashes_by_task(
    paths: Sequence[Path], results: Sequence[dict[str, Any]]
) -> dict[str, dict[str, list[str]]]:
    """task → dataset content hash → the cell files that hold it."""
    by_task: dict[str, dict[str, list[str]]] = {}
    for path, result in zip(paths, results, strict=True):
        task, recorded = result["cell"]["task"], result["dataset"]["content_hash"]
        by_task.setdefault(task, {}).setdefault(recorded, []).append(path.name)
    return by_task


def _where(hashes: dict[str, list[str]]) -> str:
    return "; ".join(f"{h[:12]}… in {', '.join(names)}" for h, names in hashes.items())


def check_datasets(cells: Sequence[Cell], out: Path) -> None:
    """Refuse a sweep whose data differ from the data ``out``'s finished cells of the
    same task were trained on (e.g. a dataset rebuilt on another machine, or replaced):
    its rows would average seeds over different datasets. Each task's data are loaded
    once, and only when some of its cells are still to run and others are finished.
    A sweep runs it through :func:`check_datasets_on`, where its cells run."""
    from doctor_rl.data.loaders import load as load_dataset
    from doctor_rl.data.loaders import resolve_source

    for cell in cells:  # the data of every cell still to run is here (cheap: nothing loaded)
        if not _finished(cell, out):
            resolve_source(_dataset_spec(cell), cell.task)
    paths = sorted((out / "cells").glob("*.json"))
    finished = _hashes_by_task(paths, [json.loads(p.read_text()) for p in paths])
    checked: set[str] = set()
    for cell in cells:
        if cell.task in checked or cell.task not in finished or _finished(cell, out):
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
                f"for {cell.task} ({_where(recorded)}){why}; "
                "rebuild the same data, or sweep into a new folder",
                field="content_hash",
            )


def _why_rebuilt_differs(
    task: str, cell_hashes: dict[str, list[str]], metadata: dict[str, Any]
) -> str:
    """When the cells' data is a recorded build: which package of this dataset's build
    differs from the recorded versions (", built with mujoco 4.1.0 (recorded: 4.0.1)")."""
    from doctor_rl.data.recorded import describe, differing, recorded_for_hash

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
            result = _claim_and_run(cell, out, progress, wait=False)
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
    entry = {"id": entry_id, "command": command, "wall_s": None, "cells": len(cells)}
    update_json(runs, lambda payload: payload.setdefault("commands", []).append(entry))
    run_cells(cells, out, executor, address, progress)
    wall = round(time.perf_counter() - started, 1)

    def finish(payload: dict[str, Any]) -> None:
        for recorded in payload.setdefault("commands", []):
            if recorded.get("id") == entry_id:
                recorded["wall_s"] = wall

    update_json(runs, finish)
    return report(out)


def _summary_wall(run_dir: Path) -> float | None:
    summary = run_dir / "train_summary.json"
    if not summary.exists():
        return None
    wall = json.loads(summary.read_text()).get("wall_s")
    return float(wall) if wall is not None else None


def _train_wall(cell: dict[str, Any]) -> float | None:
    """A cell's training wall time. A cell whose invocation only reused a trained run
    (train_wall_s ≈ 0) takes the run's own — that run's last training segment (from its
    ``train_summary.json``), a lower bound if the training itself was resumed — as the
    cell recorded it (``run_train_wall_s``) or, for cells written before that field,
    from the run folder if it is still there; None (d3rlpy runs have no summary) when
    neither is known."""
    if cell["train_wall_s"] >= 1.0:
        return float(cell["train_wall_s"])
    if cell.get("run_train_wall_s") is not None:
        return float(cell["run_train_wall_s"])
    return _summary_wall(Path(cell["run"]))


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    array = np.asarray(values, dtype=np.float64)
    return float(array.mean()), float(array.std())


def _seconds(value: float | None) -> str:
    return "–" if value is None else f"{value:.0f}"


def _train_seconds(entry: dict[str, Any]) -> str:
    """The mean training wall, and over how many seeds when not all of them are known."""
    known, seeds = entry.get("train_wall_seeds", len(entry["seeds"])), len(entry["seeds"])
    text = _seconds(entry["train_wall_s"])
    return text if known in (0, seeds) else f"{text} ({known} of {seeds})"


def report(out: Path) -> dict[str, Any]:
    """Rebuild ``benchmark.json`` and ``benchmark.md`` from ``out/cells/*.json``."""
    paths = sorted((out / "cells").glob("*.json"))
    if not paths:
        raise FileNotFoundError(f"{out}/cells holds no cell results; run `doctor-rl benchmark`")
    cells = [json.loads(p.read_text()) for p in paths]
    names = dict.fromkeys(c["cell"]["task"] for c in cells)
    # A row averages seeds, and a table compares methods, on one dataset.
    for task, hashes in _hashes_by_task(paths, cells).items():
        if len(hashes) > 1:
            raise DatasetError(
                str(out / "cells"),
                f"the {task} cells were trained on different datasets ({_where(hashes)}); "
                "move one dataset's cells to another folder",
                field="dataset.content_hash",
            )
    tasks = sorted(names, key=_task_order)
    methods = [m for m in BENCHMARK_METHODS if any(c["cell"]["method"] == m for c in cells)]
    table: dict[str, dict[str, dict[str, Any]]] = {}
    for task in tasks:
        for method in methods:
            mine = [c for c in cells if c["cell"]["task"] == task and c["cell"]["method"] == method]
            if not mine:
                continue
            entry: dict[str, Any] = {"seeds": sorted(c["cell"]["seed"] for c in mine)}
            for which in ("last", "best"):
                mean, std = _mean_std([c[which]["normalized_mean"] for c in mine])
                entry[which] = {"mean": round(mean, 2), "std": round(std, 2)}
            walls = [w for w in map(_train_wall, mine) if w is not None]
            entry["curve"] = _curve(mine)
            entry["train_wall_s"] = round(float(np.mean(walls)), 1) if walls else None
            entry["train_wall_seeds"] = len(walls)  # of len(seeds): the others unknown
            entry["eval_wall_s"] = round(float(np.mean([c["eval_wall_s"] for c in mine])), 1)
            entry["dataset_hash"] = mine[0]["dataset"]["content_hash"]
            entry["label"] = mine[0]["dataset"].get("label")
            table.setdefault(task, {})[method] = entry
    commands = out / "commands.json"
    summary = {
        "tasks": tasks,
        "methods": methods,
        "table": table,
        "commands": json.loads(commands.read_text())["commands"] if commands.exists() else [],
        "cells": [p.name for p in paths],
        "code_versions": sorted({c["code_version"] for c in cells}),
        "machine": cells[0]["machine"],
    }
    write_json(out / "benchmark.json", summary)
    write_text_atomic(out / "benchmark.md", format_table(summary))
    plot_curves(summary, out / "benchmark_curves.png")
    return summary


def _curve(cells: Sequence[dict[str, Any]]) -> dict[str, list[float]]:
    """Normalised score against training step, mean and std over the cells' seeds, at
    the checkpoint steps every seed evaluated."""
    by_seed = [{c["step"]: c["normalized_mean"] for c in cell["checkpoints"]} for cell in cells]
    steps = sorted(set.intersection(*(set(scores) for scores in by_seed)))
    means, stds = zip(*(_mean_std([s[step] for s in by_seed]) for step in steps), strict=True)
    return {
        "steps": steps,
        "mean": [round(v, 2) for v in means],
        "std": [round(v, 2) for v in stds],
    }


def plot_curves(summary: dict[str, Any], path: Path) -> None:
    """One panel per task: each method's normalised score at every checkpoint (mean ±
    std over seeds), with each task's dataset hash and the code version on the figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks, table = summary["tasks"], summary["table"]
    columns = min(3, len(tasks))
    rows = -(-len(tasks) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.6 * columns, 3.6 * rows), squeeze=False)
    for ax, task in zip(axes.flat, tasks, strict=False):
        hashes = set()
        for method, entry in table[task].items():
            curve = entry["curve"]
            steps, mean, std = (np.asarray(curve[k], dtype=float) for k in ("steps", "mean", "std"))
            ax.plot(steps, mean, "o-", ms=3, label=f"{method} ({len(entry['seeds'])})")
            ax.fill_between(steps, mean - std, mean + std, alpha=0.15)
            hashes.add(str(entry["dataset_hash"])[:12])
        ax.set_title(f"{task} · data {', '.join(sorted(hashes))}", fontsize=9)
        ax.set_xlabel("training step")
        ax.set_ylabel("normalised score")
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(tasks) :]:
        ax.set_visible(False)
    footer = f"mean ± std over seeds (n); code {', '.join(summary['code_versions'])}"
    footer = textwrap.fill(footer, width=int(40 * columns))  # long version lists wrap
    fig.text(0.01, 0.005, footer, fontsize=6, color="grey", va="bottom")
    fig.tight_layout(rect=(0, 0.015 * (1 + footer.count("\n")) + 0.01, 1, 1))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


# The paper's tables: Gym locomotion (Table 1), then Maze2D and Adroit (Table 3).
_FAMILY_ORDER = ("locomotion", "maze2d", "adroit")
_REGISTRY_ORDER = {name: i for i, name in enumerate(TASKS)}


def _family(task: str) -> str:
    return TASKS[task].family if task in TASKS else "other"


def _task_order(task: str) -> tuple[int, int, str]:
    """The paper's order: by family as in its tables, then the registry's order."""
    family = _family(task)
    rank = _FAMILY_ORDER.index(family) if family in _FAMILY_ORDER else len(_FAMILY_ORDER)
    return rank, _REGISTRY_ORDER.get(task, len(_REGISTRY_ORDER)), task


def format_table(summary: dict[str, Any]) -> str:
    methods, tasks, table = summary["methods"], summary["tasks"], summary["table"]
    families = list(dict.fromkeys(_family(task) for task in tasks))
    lines: list[str] = []
    for which, title in (("last", "last checkpoint"), ("best", "best checkpoint")):
        lines += [
            f"Normalised score, {title} (mean ± std over seeds; 10 episodes per checkpoint):",
            "",
            "| task | " + " | ".join(methods) + " |",
            "|" + "---|" * (len(methods) + 1),
        ]
        for family in families:  # one block and one Sum per family, as in the paper
            sums = dict.fromkeys(methods, 0.0)
            complete = dict.fromkeys(methods, True)
            for task in (t for t in tasks if _family(t) == family):
                cells = []
                for method in methods:
                    entry = table[task].get(method)
                    if entry is None:
                        cells.append("–")
                        complete[method] = False
                        continue
                    sums[method] += entry[which]["mean"]
                    seeds = len(entry["seeds"])
                    spread = f" ± {entry[which]['std']:.1f}" if seeds > 1 else ""  # 1 seed: none
                    cells.append(f"{entry[which]['mean']:.1f}{spread} ({seeds})")
                lines.append(f"| {task} | " + " | ".join(cells) + " |")
            label = "**Sum**" if len(families) == 1 else f"**Sum, {family}**"
            lines.append(
                f"| {label} | "
                + " | ".join(f"{sums[m]:.1f}" if complete[m] else "–" for m in methods)
                + " |"
            )
        lines.append("")
    lines += [
        "(n) = seeds. Wall time per cell, mean (train + evaluation of every checkpoint; "
        "where a later invocation reused a trained run, its training time is the run's "
        "`train_summary.json` — its last training segment; (k of n): known for k of the "
        "n seeds; – where unknown):",
        "",
    ]
    lines += ["| task | method | train s | eval s | dataset hash |", "|---|---|---|---|---|"]
    local = False
    for task in tasks:
        for method, entry in table[task].items():
            local = local or entry.get("label") == LOCAL_LABEL
            lines.append(
                f"| {task} | {method} | {_train_seconds(entry)} "
                f"| {entry['eval_wall_s']:.0f} "
                f"| `{str(entry['dataset_hash'])[:12]}` |"
            )
    lines.append("")
    if local:
        lines.append(
            "Scores on locally built D4RL-style data are comparable inside doctor-rl only, "
            "not with published D4RL numbers."
        )
        lines.append("")
    m = summary["machine"]
    lines.append(
        f"Machine: {m.get('processor')}, {m.get('cpu_count')} CPUs"
        + (f", {m['gpu']}" if m.get("gpu") else "")
        + f"; code {', '.join(summary['code_versions'])}."
    )
    for entry in summary["commands"]:
        wall = "stopped before the end" if entry["wall_s"] is None else f"{entry['wall_s']} s"
        lines.append(f"Command: `{entry['command']}` ({entry['cells']} cells, {wall})")
    return "\n".join(lines) + "\n"
