"""One (task, method, seed) cell: train, evaluate every checkpoint, write its JSON."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from doctor_rl.config import TrainConfig, config_differences
from doctor_rl.core.files import (
    held_elsewhere,
    locked,
    write_json,
)
from doctor_rl.core.provenance import code_version, package_versions
from doctor_rl.core.records import read_json_object, require_keys
from doctor_rl.core.run_folder import read_dataset_record
from doctor_rl.methods import ALL_METHODS, is_external
from doctor_rl.tasks import get_task

if TYPE_CHECKING:
    from doctor_rl.doctor.double_check import DoubleCheckConfig


BENCHMARK_METHODS = ALL_METHODS  # ours, then d3rlpy's (doctor_rl.methods)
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
    # Steps between evaluated checkpoints (the run checkpoints at this interval; E1 v03:
    # 2500, 8 checkpoints of a 20k run). None: the preset's checkpoint interval.
    eval_every: int | None = None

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


def _step_of(checkpoint: Path) -> int:
    """The step a checkpoint was saved at: ``step_00002500`` (ours, a folder) or
    ``step_00002500.<ext>`` (d3rlpy's, a file)."""
    return int(checkpoint.stem.split("_")[1])


def on_cadence(saved: list[Path], every: int, steps: int) -> list[Path]:
    """The checkpoints a cell evaluates: every ``every`` steps and the last one. A
    checkpoint that a stop wrote between them (SIGTERM, ``until``) is there to resume
    from, not to be scored: a cell stopped and resumed is scored like one that was not."""
    return [c for c in saved if _step_of(c) % every == 0 or _step_of(c) == steps]


def _train_ours(cell: Cell, run_dir: Path, progress: bool) -> tuple[Any, int | None, list[Path]]:
    from doctor_rl.core.checkpoint import latest_checkpoint
    from doctor_rl.train import train_or_reuse

    config = cell_config(cell)
    existing = latest_checkpoint(run_dir)
    resumed_from = _step_of(existing) if existing is not None else None
    train_or_reuse(config, run_dir, progress=progress)
    saved = on_cadence(_checkpoint_folders(run_dir), config.runtime.checkpoint_every, config.steps)
    return config, resumed_from, saved


def _train_d3rlpy(cell: Cell, run_dir: Path) -> tuple[Any, None, list[Path]]:
    """d3rlpy baselines get the preset's step count and checkpoint interval."""
    from doctor_rl.data.loaders import load as load_dataset
    from doctor_rl.external.d3rlpy_adapter import (
        BaselineConfig,
        checkpoints,
        final_checkpoint,
        train_d3rlpy,
    )
    from doctor_rl.methods import preset

    ours = preset(cell.preset, task=cell.task, seed=cell.seed, **_cadence(cell), **cell.overrides)
    config = BaselineConfig(
        task=cell.task,
        method=cell.method,
        seed=cell.seed,
        steps=ours.steps,
        checkpoint_every=ours.runtime.checkpoint_every,
        dataset=ours.dataset,
        threads=ours.runtime.threads,
        device=ours.runtime.device,
    )
    if not final_checkpoint(config, run_dir).exists():  # (loading the data only when needed)
        dataset = load_dataset(config.dataset or config.task, task=config.task)
        train_d3rlpy(config, run_dir, dataset)
    return config, None, on_cadence(checkpoints(run_dir), config.checkpoint_every, config.steps)


def _double_check(cell: Cell) -> DoubleCheckConfig | None:
    """The double check the cell's method acts through (Doctor, MTM); None: DT, d3rlpy."""
    from doctor_rl.doctor.double_check import DoubleCheckConfig
    from doctor_rl.methods import METHODS

    if cell.method not in METHODS or not METHODS[cell.method].double_check:
        return None
    return DoubleCheckConfig(num_candidates=cell.num_candidates, mode="alignment")


# What the table reads of a cell's JSON, and of a checkpoint's cached evaluation.
CELL_FIELDS = (
    "cell.task",
    "cell.method",
    "cell.seed",
    "last.normalized_mean",
    "best.normalized_mean",
    "checkpoints",
    "eval_wall_s",
    "dataset.content_hash",
    "code_version",
    "machine",
)
_EVAL_FIELDS = (
    "target_return",
    "return_mean",
    "return_std",
    "normalized_mean",
    "normalized_std",
    "returns",
    "reference",
)


def read_cell(path: Path) -> dict[str, Any]:
    """A cell's result file, or a one-line error naming it and what it lacks."""
    return require_keys(read_json_object(path), path, *CELL_FIELDS)


def finished_cell(cell: Cell, out: Path) -> dict[str, Any] | None:
    """The cell's result if it is finished and still valid, else None. A Doctor / MTM
    cell evaluated under another double-check config (e.g. the bf16 one of older
    versions) is not: it is evaluated again, its training reused."""
    path = out / "cells" / f"{cell.name}.json"
    if not path.exists():
        return None
    finished = read_cell(path)
    _check_cell_config(cell, finished, path)
    check = _double_check(cell)
    if check is not None and finished.get("double_check") != check.to_dict():
        return None
    return finished


def cell_config(cell: Cell) -> TrainConfig:
    """The TrainConfig a cell of one of our methods trains with."""
    from doctor_rl.methods import preset

    return preset(
        cell.preset,
        task=cell.task,
        method=cell.method,
        seed=cell.seed,
        # Every checkpoint is evaluated (the learning curves), and evaluated again when
        # the double-check config changes: a cell keeps them all.
        **{"keep_checkpoints": 0, **_cadence(cell), **cell.overrides},
    )


def _cadence(cell: Cell) -> dict[str, Any]:
    """A cell with ``eval_every`` checkpoints (so evaluates) at that interval."""
    return {} if cell.eval_every is None else {"checkpoint_every": cell.eval_every}


def _check_cell_config(cell: Cell, finished: dict[str, Any], path: Path) -> None:
    """A finished cell of our methods counts only for the config the sweep asks for (a
    sweep with another --steps, --mask-ratios or --recon-weights into the same folder
    took its cells as done); a differing one is refused, naming the fields."""
    from doctor_rl.methods import METHODS

    if cell.method not in METHODS:
        return
    saved = TrainConfig.from_dict(finished["config"], f"{path}: config")
    differ = config_differences(saved, cell_config(cell), steps=True)
    if differ:
        raise ValueError(
            f"{path} was made with another config ({differ}); give this sweep another --out"
        )


def cell_state(cell: Cell, out: Path) -> str:
    """Where a cell stands in ``out``, from its files alone: ``done`` (its result exists
    and is valid), ``started: …`` (checkpoints saved and evaluated so far) or ``to do``."""
    if finished_cell(cell, out) is not None:
        return "done"
    run_dir = out / "runs" / cell.name
    if held_elsewhere(run_dir):
        return "running in another process"
    saved = sorted((run_dir / "checkpoints").glob("step_*"))  # folders or .safetensors
    evaluated = len(list((run_dir / "eval").glob("bench_*.json")))
    if not saved and not evaluated:
        return "to do"
    last = _step_of(saved[-1]) if saved else 0
    return f"started: {len(saved)} checkpoints (last step {last}), {evaluated} evaluated"


def plan_cells(
    tasks: Sequence[str], methods: Sequence[str], seeds: Sequence[int], **cell_fields: Any
) -> list[Cell]:
    """The cells of a sweep in the order they run. Seed-major: a sweep stopped early
    leaves whole seeds (every task and method)."""
    for method in methods:
        is_external(method)  # an unknown name is refused, naming the registered ones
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
    result = claim_and_run(cell, out, progress, wait=True)
    assert result is not None  # waited for the claim, so it ran (or was read back)
    return result


def claim_and_run(cell: Cell, out: Path, progress: bool, wait: bool) -> dict[str, Any] | None:
    """:func:`run_cell`; with ``wait=False`` a cell claimed elsewhere is left: None."""
    is_external(cell.method)  # an unknown name is refused, naming the registered ones
    finished = finished_cell(cell, out)
    if finished is not None:
        return finished
    with locked(out / "runs" / cell.name, wait=wait) as claimed:
        if not claimed:
            return None
        return _train_and_evaluate(cell, out, progress)


def _train_and_evaluate(cell: Cell, out: Path, progress: bool) -> dict[str, Any]:
    from doctor_rl.agent import load
    from doctor_rl.evaluate import EvaluatedAgent, evaluate
    from doctor_rl.external.d3rlpy_adapter import D3rlpyAgent

    check = _double_check(cell)
    path = out / "cells" / f"{cell.name}.json"
    finished = finished_cell(cell, out)  # again: another process may have finished it
    if finished is not None:
        return finished
    run_dir = out / "runs" / cell.name
    started = time.perf_counter()
    external = is_external(cell.method)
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
            payload = require_keys(read_json_object(cache), cache, *_EVAL_FIELDS)
        else:
            agent: EvaluatedAgent = D3rlpyAgent.load(folder) if external else load(folder)
            target = agent.normalization.dataset_return_max
            payload = evaluate(agent, target, cell.episodes, seed=0, double_check=check).payload
            cache.parent.mkdir(parents=True, exist_ok=True)
            write_json(cache, payload)
        scores.append(
            {
                "step": _step_of(folder),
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
        "run_train_wall_s": summary_wall(run_dir),  # the run's, if this call reused it
        "eval_wall_s": round(eval_wall, 1),
        "reference": payload["reference"],
        "return_token": payload.get("return_token"),
        "code_version": code_version(),
        "package_versions": package_versions(),
        "machine": machine(),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, result)
    written = read_cell(path)  # as a later call reads it back
    return written


def summary_wall(run_dir: Path) -> float | None:
    summary = run_dir / "train_summary.json"
    if not summary.exists():
        return None
    wall = read_json_object(summary).get("wall_s")
    return float(wall) if wall is not None else None
