"""The README's main job: a small Maze2D umaze dataset, the ``cpu`` preset, and an
evaluation at three target returns: low (25th percentile) and the median of the
returns of the episodes that reach the goal (most Maze2D episodes never pass it and
return 0), and 1.5 × the dataset's max.

Everything lands in the output folder: the run (checkpoints, metrics), one
evaluation JSON per target, ``quickstart.json``, ``quickstart.md`` (the printed
table) and ``quickstart.png`` (target vs achieved). Re-running resumes or reuses.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from doctor_rl.checkpoint import latest_checkpoint
from doctor_rl.config import preset
from doctor_rl.double_check import DoubleCheckConfig
from doctor_rl.files import write_json
from doctor_rl.provenance import code_version

TASK = "maze2d-umaze"


def _dataset(steps: int, seed: int, progress: bool) -> Any:
    from doctor_rl.data import minari_io
    from doctor_rl.data.build import build_dataset
    from doctor_rl.data.loaders import load_minari

    dataset_id = f"doctor-rl/{TASK}-quickstart-{steps // 1000}k-s{seed}-v0"
    if not minari_io.is_local(dataset_id):
        build_dataset(TASK, steps=steps, seed=seed, progress=progress, dataset_id=dataset_id)
    # Read back what was written, so the run records the dataset's source and metadata.
    return load_minari(dataset_id, task=TASK)


def run_quickstart(
    out: Path,
    dataset_steps: int = 100_000,
    preset_name: str = "cpu",
    seed: int = 0,
    episodes: int = 10,
    num_candidates: int = 64,
    progress: bool = True,
    **overrides: Any,
) -> dict[str, Any]:
    from doctor_rl.agent import load
    from doctor_rl.evaluate import evaluate
    from doctor_rl.train import Trainer

    started = time.perf_counter()
    dataset = _dataset(dataset_steps, seed, progress)
    config = preset(preset_name, task=TASK, seed=seed, **overrides)
    run_dir = out / "run"
    existing = latest_checkpoint(run_dir)
    if existing is None or int(existing.name.split("_")[1]) < config.steps:
        Trainer(config, run_dir, dataset=dataset, progress=progress).train(
            resume=existing is not None
        )
    train_s = time.perf_counter() - started
    agent = load(run_dir)
    norm = agent.normalization
    # Most Maze2D episodes never pass the evaluation goal (return 0): take the low and
    # median targets over the episodes that do, so that neither target is 0.
    returns = dataset.episode_returns(config.discount)
    rewarded = returns[returns > 0] if (returns > 0).any() else returns
    targets = {
        "low": float(np.percentile(rewarded, 25)),
        "median": float(np.median(rewarded)),
        "above max": 1.5 * norm.dataset_return_max,
    }
    check = DoubleCheckConfig(num_candidates=num_candidates)
    rows = []
    for name, target in targets.items():
        result = evaluate(
            agent, target, episodes=episodes, seed=seed, double_check=check, progress=progress
        )
        result.save(out / f"eval_{name.replace(' ', '_')}.json")
        rows.append(
            {
                "target": name,
                "target_return": round(target, 3),
                "achieved_discounted": round(float(result.discounted_returns.mean()), 3),
                "achieved_discounted_std": round(float(result.discounted_returns.std()), 3),
                "achieved_return": round(result.mean, 3),
                "achieved_return_std": round(result.std, 3),
                "normalized_score": round(float(result.normalized.mean()), 2),
                "normalized_score_std": round(float(result.normalized.std()), 2),
            }
        )
    wall = time.perf_counter() - started
    summary = {
        "task": TASK,
        "label": agent.dataset_record.get("label"),
        "dataset": {k: agent.dataset_record.get(k) for k in ("source", "content_hash")},
        "dataset_return_min_max_median": [
            norm.dataset_return_min,
            norm.dataset_return_max,
            norm.dataset_return_median,
        ],
        "preset": preset_name,
        "config": config.to_dict(),
        "double_check": check.to_dict(),
        "episodes": episodes,
        "seed": seed,
        "rows": rows,
        "train_wall_s": round(train_s, 1),
        "wall_s": round(wall, 1),
        "code_version": code_version(),
        "reference": agent.task.reference().source,
    }
    write_json(out / "quickstart.json", summary)
    table = format_table(summary)
    (out / "quickstart.md").write_text(table + "\n")
    plot_quickstart(summary, out / "quickstart.png")
    return summary


def format_table(summary: dict[str, Any]) -> str:
    gamma = summary["config"]["discount"]
    lines = [
        f"{summary['task']} ({summary['label']}), preset {summary['preset']}, "
        f"seed {summary['seed']}, {summary['episodes']} episodes, "
        f"N={summary['double_check']['num_candidates']}, "
        f"dataset {summary['dataset']['content_hash'][:12]}",
        "",
        f"| target | target return (γ={gamma}) | achieved (γ={gamma}) | achieved return "
        "| normalised score |",
        "|---|---|---|---|---|",
    ]
    for row in summary["rows"]:
        lines.append(
            f"| {row['target']} | {row['target_return']:.2f} | "
            f"{row['achieved_discounted']:.2f} ± {row['achieved_discounted_std']:.2f} | "
            f"{row['achieved_return']:.1f} ± {row['achieved_return_std']:.1f} | "
            f"{row['normalized_score']:.1f} ± {row['normalized_score_std']:.1f} |"
        )
    lines.append("")
    lines.append(f"wall time {summary['wall_s']} s (training {summary['train_wall_s']} s)")
    return "\n".join(lines)


def plot_quickstart(summary: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = summary["rows"]
    targets = [r["target_return"] for r in rows]
    achieved = [r["achieved_discounted"] for r in rows]
    errors = [r["achieved_discounted_std"] for r in rows]
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    top = max(max(targets), max(a + e for a, e in zip(achieved, errors, strict=True))) * 1.1
    ax.plot([0, top], [0, top], "k--", lw=1, label="ideal")
    ax.errorbar(targets, achieved, yerr=errors, fmt="o-", capsize=4, label="Doctor")
    ax.axvline(
        summary["dataset_return_min_max_median"][1], color="grey", lw=1, ls=":", label="dataset max"
    )
    for r in rows:
        ax.annotate(
            r["target"],
            (r["target_return"], r["achieved_discounted"]),
            textcoords="offset points",
            xytext=(5, -12),
            fontsize=8,
        )
    gamma = summary["config"]["discount"]
    ax.set_xlabel(f"target return (discounted, γ={gamma})")
    ax.set_ylabel(f"achieved return (discounted, γ={gamma})")
    ax.set_title(f"{summary['task']} — {summary['preset']} preset", fontsize=10)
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
