"""The README's main job: the skill dial. Build a dataset that spans weak to good
behaviour, train Doctor on it at a small CPU budget, and ask for returns across the
data's range and above it: the table (target → achieved, normalised score), a plot of
achieved vs target with the ideal diagonal, and a JSON.

The default stage is ``hopper-short-replay`` (every transition of a short PPO run on
Hopper, returns ≈ 3 … 2200: doctor_rl.data.locomotion), chosen by measurement over
Maze2D umaze, whose sparse reward sends every positive target straight to the goal
(docs/results/quickstart/quickstart.md says what was tried). ``--task maze2d-umaze`` still runs
the old stage.

Targets: the data's deciles p10, p30, p50, p70, p90 of the episode returns (of the
rewarded episodes, for Maze2D, where most return 0) — graded by the bar — then the
data's max and 1.25 × the max, reported whatever they show. Everything lands in the
output folder: the run, one evaluation JSON per target, ``quickstart.json``,
``quickstart.md`` (the printed table) and ``quickstart.png``; ``publish`` copies the last
three to a results folder.
Re-running resumes or reuses the run.
"""

from __future__ import annotations

import dataclasses
import itertools
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from doctor_rl.core.checkpoint import latest_checkpoint
from doctor_rl.core.files import write_json, write_text_atomic
from doctor_rl.core.provenance import code_version
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.methods import preset


@dataclass(frozen=True)
class Stage:
    """One task the main job can run, with the budget chosen for it by measurement."""

    task: str
    overrides: dict[str, Any] = field(default_factory=dict)  # on the ``cpu`` preset
    episodes: int = 5
    num_candidates: int = 16
    dataset_steps: int | None = None  # Maze2D: the size of its own small dataset
    # torch threads for training and evaluation. The float results depend on it (a
    # reduction splits by thread), so it is fixed, not the machine's core count: the
    # recorded tables were made at 2 threads, and a 1-core run of the same command gives
    # another table (docs/results/quickstart/threads_amd_epyc/).
    threads: int = 2


STAGES: dict[str, Stage] = {
    # Measured (docs/results/quickstart/stages/): the smallest budget of those tried that
    # dials at every decile (3000 steps did not), ≈ 3 min of training on 2 cores.
    "hopper-short-replay": Stage(
        "hopper-short-replay",
        overrides={"steps": 3500, "warmup_steps": 350, "checkpoint_every": 1000},
    ),
    # The 0.1 main job (5000 steps of the cpu preset, ≈ 20 min here).
    "maze2d-umaze": Stage("maze2d-umaze", episodes=10, num_candidates=64, dataset_steps=100_000),
}
DEFAULT_TASK = "hopper-short-replay"
GRADED_PERCENTILES = (10, 30, 50, 70, 90)  # the targets the bar grades (deciles of the data)
ABOVE_MAX = 1.25  # the target above the data: this × the data's max return


def _dataset(stage: Stage, seed: int, progress: bool) -> Any:
    from doctor_rl.data import minari_io
    from doctor_rl.data.build import build_dataset
    from doctor_rl.data.loaders import load_minari
    from doctor_rl.tasks import get_task

    task = get_task(stage.task)
    if stage.dataset_steps is not None:
        dataset_id = f"doctor-rl/{task.name}-quickstart-{stage.dataset_steps // 1000}k-s{seed}-v0"
    else:
        dataset_id = task.local_dataset_id if seed == 0 else f"doctor-rl/{task.name}-s{seed}-v0"
    if not minari_io.is_local(dataset_id):
        build_dataset(
            task.name,
            steps=stage.dataset_steps,
            seed=seed,
            progress=progress,
            dataset_id=dataset_id,
            log=print if progress else None,
        )
    # Read back what was written, so the run records the dataset's source and metadata.
    return load_minari(dataset_id, task=task.name)


def dial_targets(returns: np.ndarray) -> list[tuple[str, float, bool]]:
    """(name, target return, graded by the bar): the deciles ``GRADED_PERCENTILES`` of
    the episode returns (of the rewarded episodes when most return 0, as on Maze2D) —
    where the data has episodes to imitate — then the data's max (one episode, far above
    the 90th percentile on a learner's replay) and ``ABOVE_MAX`` × the max."""
    rewarded = returns[returns > 0] if (returns > 0).mean() < 0.5 else returns
    graded = [(f"p{q}", float(np.percentile(rewarded, q)), True) for q in GRADED_PERCENTILES]
    high = float(returns.max())
    return [*graded, ("max", high, False), (f"{ABOVE_MAX:g}×max", ABOVE_MAX * high, False)]


def dial_summary(rows: list[dict[str, Any]], data_min: float, data_max: float) -> dict[str, Any]:
    """How well the dial holds at the graded targets (the data's deciles): does the
    achieved return rise with the target at every step, and the mean |achieved − target|
    as a share of the data's return range (the bar: rises everywhere, ≤ 15 %)."""
    graded = [r for r in rows if r["graded"]]
    achieved = [r["achieved_return"] for r in graded]
    errors = [abs(r["achieved_return"] - r["target_return"]) for r in graded]
    span = max(data_max - data_min, 1e-9)
    return {
        "rises_at_every_step": all(b > a for a, b in itertools.pairwise(achieved)),
        "mean_abs_error": float(np.mean(errors)),
        "mean_abs_error_share_of_range": float(np.mean(errors) / span),
        "data_return_range": [data_min, data_max],
        "graded_targets": [r["target"] for r in graded],
    }


def run_quickstart(
    out: Path,
    task: str = DEFAULT_TASK,
    preset_name: str = "cpu",
    seed: int = 0,
    episodes: int | None = None,
    num_candidates: int | None = None,
    dataset_steps: int | None = None,
    progress: bool = True,
    method: str = "doctor",
    threads: int | None = None,
    **overrides: Any,
) -> dict[str, Any]:
    """``method``: doctor (the main job); mtm or dt to compare stages and budgets
    (benchmarks/diagnostics/quickstart_stage.py). ``overrides``: config fields over the stage's.
    ``threads``: torch threads (default: the stage's); the caller's count is restored after."""
    from doctor_rl.agent import load
    from doctor_rl.core.devices import torch_threads
    from doctor_rl.evaluate import evaluate_targets
    from doctor_rl.train import Trainer

    if task not in STAGES:
        raise ValueError(f"--task must be one of {', '.join(STAGES)}, got {task!r}")
    stage = STAGES[task]
    if dataset_steps is not None:
        if stage.dataset_steps is None:
            raise ValueError(f"--dataset-steps applies to maze2d-umaze only, not {task}")
        stage = dataclasses.replace(stage, dataset_steps=dataset_steps)
    threads = stage.threads if threads is None else threads
    if threads < 1:
        raise ValueError(f"--threads must be at least 1, got {threads}")
    with torch_threads(threads):
        episodes = episodes or stage.episodes
        num_candidates = num_candidates or stage.num_candidates
        started = time.perf_counter()
        dataset = _dataset(stage, seed, progress)
        data_s = time.perf_counter() - started
        chosen = {**stage.overrides, **overrides} if preset_name == "cpu" else dict(overrides)
        chosen["threads"] = threads
        config = preset(preset_name, task=task, seed=seed, method=method, **chosen)
        run_dir = out / "run"
        existing = latest_checkpoint(run_dir)
        if existing is None or int(existing.name.split("_")[1]) < config.steps:
            Trainer(config, run_dir, dataset=dataset, progress=progress).train(
                resume=existing is not None
            )
        train_s = time.perf_counter() - started - data_s
        agent = load(run_dir)
        norm = agent.normalization
        returns = dataset.episode_returns(config.discount)
        targets = dial_targets(returns)
        check = DoubleCheckConfig(num_candidates=num_candidates)
        results = evaluate_targets(
            agent,
            [t for _, t, _ in targets],
            episodes=episodes,
            seed=seed,
            double_check=check,
            progress=progress,
        )
        eval_s = time.perf_counter() - started - data_s - train_s
        rows = []
        for (name, target, graded), result in zip(targets, results, strict=True):
            result.save(out / f"eval_{name.replace(' ', '_').replace('×', 'x')}.json")
            rows.append(
                {
                    "target": name,
                    "target_return": round(target, 3),
                    "graded": graded,
                    "achieved_return": round(float(result.discounted_returns.mean()), 3),
                    "achieved_return_std": round(float(result.discounted_returns.std()), 3),
                    "episode_length": round(float(result.lengths.mean()), 1),
                    "normalized_score": round(float(result.normalized.mean()), 2),
                    "normalized_score_std": round(float(result.normalized.std()), 2),
                }
            )
        wall = time.perf_counter() - started
        summary = {
            "task": task,
            "label": agent.dataset_record.get("label"),
            "dataset": {k: agent.dataset_record.get(k) for k in ("source", "content_hash")},
            "dataset_return_min_max_median": [
                norm.dataset_return_min,
                norm.dataset_return_max,
                norm.dataset_return_median,
            ],
            "preset": preset_name,
            "method": method,
            "config": config.to_dict(),
            "double_check": check.to_dict(),
            "episodes": episodes,
            "seed": seed,
            "threads": threads,
            "rows": rows,
            "dial": dial_summary(rows, norm.dataset_return_min, norm.dataset_return_max),
            "data_wall_s": round(data_s, 1),
            "train_wall_s": round(train_s, 1),
            "eval_wall_s": round(eval_s, 1),
            "wall_s": round(wall, 1),
            "code_version": code_version(),
            "reference": agent.task.reference().source,
        }
        write_json(out / "quickstart.json", summary)
        write_text_atomic(out / "quickstart.md", format_table(summary) + "\n")
        plot_quickstart(summary, out / "quickstart.png")
        return summary


def publish(out: Path, results: Path) -> list[Path]:
    """Copy the main job's table, JSON and plot to ``results`` (docs/results/quickstart/)."""
    results.mkdir(parents=True, exist_ok=True)
    copied = []
    for name in ("quickstart.md", "quickstart.json", "quickstart.png"):
        shutil.copyfile(out / name, results / name)
        copied.append(results / name)
    return copied


def format_table(summary: dict[str, Any]) -> str:
    gamma = summary["config"]["discount"]
    low, high = summary["dial"]["data_return_range"]
    threads = f"{summary['threads']} torch threads, " if "threads" in summary else ""
    lines = [
        f"{summary['task']} ({summary['label']}), {summary.get('method', 'doctor')}, "
        f"preset {summary['preset']} "
        f"({summary['config']['steps']} steps), seed {summary['seed']}, {threads}"
        f"{summary['episodes']} episodes per target, "
        f"N={summary['double_check']['num_candidates']}, "
        f"dataset {summary['dataset']['content_hash'][:12]} (returns {low:.0f} … {high:.0f})",
        "",
        f"| target | target return (γ={gamma:g}) | achieved return | episode length "
        "| normalised score |",
        "|---|---|---|---|---|",
    ]
    for row in summary["rows"]:
        lines.append(
            f"| {row['target']} | {row['target_return']:.1f} | "
            f"{row['achieved_return']:.1f} ± {row['achieved_return_std']:.1f} | "
            f"{row['episode_length']:.0f} | "
            f"{row['normalized_score']:.1f} ± {row['normalized_score_std']:.1f} |"
        )
    dial = summary["dial"]
    lines += [
        "",
        f"at the data's deciles ({', '.join(dial['graded_targets'])}): achieved rises with "
        "the target at every step: "
        f"{'yes' if dial['rises_at_every_step'] else 'no'}; mean |achieved − target| "
        f"{dial['mean_abs_error']:.1f} = {100 * dial['mean_abs_error_share_of_range']:.1f}% "
        "of the data's return range",
        f"wall time {summary['wall_s']} s (data {summary['data_wall_s']} s, training "
        f"{summary['train_wall_s']} s, evaluation {summary['eval_wall_s']} s)",
        f"made by `doctor-rl quickstart --task {summary['task']} --seed {summary['seed']}` "
        f"at {summary['code_version']}; plot quickstart.png, everything in quickstart.json",
    ]
    return "\n".join(lines)


def plot_quickstart(summary: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = summary["rows"]
    targets = [r["target_return"] for r in rows]
    achieved = [r["achieved_return"] for r in rows]
    errors = [r["achieved_return_std"] for r in rows]
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    top = max(max(targets), max(a + e for a, e in zip(achieved, errors, strict=True))) * 1.08
    ax.plot([0, top], [0, top], "k--", lw=1, label="ideal (achieved = target)")
    ax.errorbar(targets, achieved, yerr=errors, fmt="o-", capsize=4, label=summary["method"])
    graded = [r["target_return"] for r in rows if r["graded"]]
    ax.axvspan(
        min(graded), max(graded), color="tab:green", alpha=0.08, label="graded: the data's deciles"
    )
    ax.axvline(
        summary["dataset_return_min_max_median"][1], color="grey", lw=1, ls=":", label="data's max"
    )
    gamma = summary["config"]["discount"]
    ax.set_xlabel(f"target return (γ={gamma:g})")
    ax.set_ylabel("achieved return (mean ± std over episodes)")
    ax.set_title(
        f"{summary['task']}: achieved vs asked-for return — {summary['config']['steps']} steps",
        fontsize=10,
    )
    ax.set_xlim(0, top)
    ax.set_ylim(0, top)
    ax.legend(fontsize=8)
    fig.text(
        0.01,
        0.01,
        f"dataset {summary['dataset']['content_hash'][:12]} · seed {summary['seed']} · "
        f"{summary['code_version']}",
        fontsize=6,
        color="grey",
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
