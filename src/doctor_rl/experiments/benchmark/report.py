"""``benchmark.md`` / ``benchmark.json`` and the learning curves, from the cell JSONs."""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from doctor_rl.core.files import (
    atomic_path,
    write_json,
    write_text_atomic,
)
from doctor_rl.core.records import read_json_object, require_keys
from doctor_rl.data.validate import DatasetError
from doctor_rl.experiments.benchmark.cells import BENCHMARK_METHODS, read_cell, summary_wall
from doctor_rl.tasks import LOCAL_LABEL, TASKS

if TYPE_CHECKING:
    pass


def summary_commands(out: Path) -> list[dict[str, Any]]:
    """The sweeps recorded in ``out/commands.json`` (none if it is absent)."""
    path = out / "commands.json"
    if not path.exists():
        return []
    return list(require_keys(read_json_object(path), path, "commands")["commands"])


def write_plan_file(out: Path, command: str, cells: Sequence[str]) -> Path:
    """``out/plan.json``: a sweep's every cell, written by ``benchmark --dry-run
    --write-plan``; the report lists those without a result as missing."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "plan.json"
    write_json(path, {"command": command, "planned": list(cells)})
    return path


def planned_cells(out: Path) -> list[str]:
    """The cells ``out/plan.json`` and the commands of ``out/commands.json`` planned, in
    that order, each once."""
    names: list[str] = []
    path = out / "plan.json"
    if path.exists():
        names += list(require_keys(read_json_object(path), path, "planned")["planned"])
    names += [name for entry in summary_commands(out) for name in entry.get("planned", [])]
    return list(dict.fromkeys(names))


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
    return summary_wall(Path(cell["run"]))


# The three scores of a cell, each labelled in the report (issue 39 item 5): the last
# checkpoint, the mean of the last three evaluated (less noisy than one checkpoint, and
# chosen without looking at the scores), and the best (an upper bound: picked by score).
SCORES = {
    "last": "last checkpoint",
    "last3": "mean of the last 3 evaluated checkpoints",
    "best": "best checkpoint (picked by its score: an upper bound)",
}


def score(cell: dict[str, Any], which: str) -> float:
    """A cell's normalised score by ``which`` (:data:`SCORES`); ``last3`` from its
    checkpoints, so cells written before it was reported have it too."""
    if which == "last3":
        return float(np.mean([c["normalized_mean"] for c in cell["checkpoints"][-3:]]))
    return float(cell[which]["normalized_mean"])


def _episodes(summary: dict[str, Any]) -> str:
    counts = summary.get("episodes") or []
    return ", ".join(str(c) for c in counts) if counts else "10"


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
    cells = [read_cell(p) for p in paths]
    names = dict.fromkeys(c["cell"]["task"] for c in cells)
    # A row averages seeds, and a table compares methods, on one dataset.
    for task, hashes in hashes_by_task(paths, cells).items():
        if len(hashes) > 1:
            raise DatasetError(
                str(out / "cells"),
                f"the {task} cells were trained on different datasets ({where_trained(hashes)}); "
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
            for which in SCORES:
                mean, std = _mean_std([score(c, which) for c in mine])
                # Unrounded: the table rounds once, to what it shows (73.354 → 73.4, not
                # 73.35 → "73.3").
                entry[which] = {"mean": mean, "std": std}
            # Per seed (JSON keys are strings), for sums over the same cells (_matched).
            entry["by_seed"] = {
                which: {str(c["cell"]["seed"]): score(c, which) for c in mine} for which in SCORES
            }
            walls = [w for w in map(_train_wall, mine) if w is not None]
            entry["curve"] = _curve(mine)
            entry["train_wall_s"] = round(float(np.mean(walls)), 1) if walls else None
            entry["train_wall_seeds"] = len(walls)  # of len(seeds): the others unknown
            entry["eval_wall_s"] = round(float(np.mean([c["eval_wall_s"] for c in mine])), 1)
            entry["dataset_hash"] = mine[0]["dataset"]["content_hash"]
            entry["label"] = mine[0]["dataset"].get("label")
            table.setdefault(task, {})[method] = entry
    recorded = summary_commands(out)
    planned = planned_cells(out)
    done = {path.stem for path in paths}
    summary = {
        "missing": [name for name in planned if name not in done],
        "tasks": tasks,
        "methods": methods,
        "table": table,
        "commands": recorded,
        "cells": [p.name for p in paths],
        "episodes": sorted({int(c["cell"].get("episodes", 10)) for c in cells}),
        "eval_every": sorted({c["cell"].get("eval_every") or 0 for c in cells}),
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


def _matched(
    table: dict[str, dict[str, dict[str, Any]]], methods: Sequence[str], tasks: Sequence[str]
) -> tuple[str, dict[str, dict[str, float]]] | None:
    """The family's sum over the same cells for every method: the tasks every method has,
    each averaged over the seeds every method has there. None when the plain sum already
    covers the same seeds of every task for every method, or when no cell is shared."""
    shared: dict[str, list[str]] = {}
    for task in tasks:
        entries = [table[task].get(m) for m in methods]
        if any(e is None for e in entries):
            continue
        common = set.intersection(*(set(e["by_seed"]["last"]) for e in entries if e))
        if common:
            shared[task] = sorted(common, key=int)
    full = all(
        sorted(table[t][m]["by_seed"]["last"], key=int) == seeds
        for t, seeds in shared.items()
        for m in methods
    )
    if not shared or (full and len(shared) == len(tasks)):
        return None
    values = {
        m: {
            which: float(
                sum(np.mean([table[t][m]["by_seed"][which][s] for s in shared[t]]) for t in shared)
            )
            for which in SCORES
        }
        for m in methods
    }
    where = "; ".join(f"{t} (seeds {', '.join(seeds)})" for t, seeds in shared.items())
    return where, values


def _matched_label(family: str, families: Sequence[str]) -> str:
    return "Matched sum" if len(families) == 1 else f"Matched sum, {family}"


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
    # Once per family, for both tables (it holds the last and the best sums).
    matched = {
        family: _matched(table, methods, [t for t in tasks if _family(t) == family])
        for family in families
    }
    for which in SCORES:
        lines += [
            f"Normalised score, {SCORES[which]} (mean ± std over seeds; "
            f"{_episodes(summary)} episodes per checkpoint):",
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
            found = matched[family]
            if found is not None:
                values = found[1]
                lines.append(
                    f"| **{_matched_label(family, families)}** | "
                    + " | ".join(f"{values[m][which]:.1f}" for m in methods)
                    + " |"
                )
        lines.append("")
    notes = [
        f"- {_matched_label(family, families)}: {found[0]}."
        for family, found in matched.items()
        if found is not None
    ]
    if notes:
        lines += [
            "Matched sum: where the seeds differ or a method lacks a task, the sum over "
            "the tasks every method has, each task's mean over the seeds every method has "
            "there, so that every method is summed over the same cells:",
            "",
            *notes,
            "",
        ]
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
    missing = summary.get("missing") or []
    if missing:
        lines += [
            "",
            f"Missing: {len(missing)} cells a recorded command or plan.json planned have no "
            f"result yet (run the command again to continue): {', '.join(missing)}.",
        ]
    return "\n".join(lines) + "\n"


def hashes_by_task(
    paths: Sequence[Path], results: Sequence[dict[str, Any]]
) -> dict[str, dict[str, list[str]]]:
    """task → dataset content hash → the cell files that hold it."""
    by_task: dict[str, dict[str, list[str]]] = {}
    for path, result in zip(paths, results, strict=True):
        task, recorded = result["cell"]["task"], result["dataset"]["content_hash"]
        by_task.setdefault(task, {}).setdefault(recorded, []).append(path.name)
    return by_task


def where_trained(hashes: dict[str, list[str]]) -> str:
    return "; ".join(f"{h[:12]}… in {', '.join(names)}" for h, names in hashes.items())
