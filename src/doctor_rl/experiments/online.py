"""Offline-to-online fine-tuning, before → after (paper Table 2 / Table 4; METHOD.md §6, E5).

For each seed: train Doctor offline (or reuse a finished run in ``out/runs``), then
fine-tune it once per exploration rule — ``boltzmann`` (the paper's Eq. 9 explorer)
and the comparison rows ``single`` (plain fine-tuning: one candidate at the target,
no double check) and ``max`` (argmax q over the candidates) — each for the same
environment-step budget. Writes into ``out``:

- ``online.json``: every evaluation (env steps, returns, normalised scores) and every
  exploration episode's return of every run, the configs, dataset hash, wall times;
- ``online.md``: the Table 4 layout — per exploration rule and budget (20k / 100k /
  200k steps) the normalised score before → after, mean ± std over seeds;
- ``online.png``: learning curves (evaluation score and exploration-episode return vs
  environment steps).

A budget larger than the run's ``env_steps`` is reported as not run. The score "at
20k" is the first evaluation at or after 20k steps (episodes end where they end).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from doctor_rl.core.checkpoint import latest_checkpoint
from doctor_rl.core.files import atomic_path, write_json, write_text_atomic
from doctor_rl.core.provenance import code_version, package_versions
from doctor_rl.core.records import read_json_object, require_keys
from doctor_rl.finetune import Explore, FinetuneConfig, FineTuner, read_csv
from doctor_rl.methods import preset
from doctor_rl.train import train_or_reuse

EXPLORE_LABELS = {
    "boltzmann": "Doctor, Boltzmann double check (Eq. 9)",
    "single": "plain fine-tuning (one candidate, no double check)",
    "max": "greedy double check (argmax q)",
}


def _finished(run_dir: Path, config: FinetuneConfig) -> bool:
    """Whether ``run_dir`` holds this config's run, done; a run with other settings
    is an error (the table would mislabel it)."""
    latest = latest_checkpoint(run_dir)
    if latest is None or not (run_dir / "finetune_summary.json").exists():
        return False
    saved = require_keys(
        read_json_object(run_dir / "finetune.json"), run_dir / "finetune.json", "config"
    )["config"]
    if not config.same_run(saved):
        raise ValueError(f"{run_dir} was fine-tuned with other settings than these")
    state = require_keys(
        read_json_object(latest / "state.json"), latest / "state.json", "env_steps"
    )
    return int(state["env_steps"]) >= config.env_steps


def run_online(
    task: str,
    seeds: Sequence[int],
    out: Path,
    *,
    preset_name: str = "cpu",
    explore: Sequence[Explore] = ("boltzmann", "single"),
    finetune: FinetuneConfig | None = None,
    report_at: Sequence[int] = (20_000, 100_000, 200_000),
    discount: float = 1.0,
    dataset_spec: str | None = None,
    progress: bool = True,
    command: str = "",
    **offline_overrides: Any,
) -> dict[str, Any]:
    from doctor_rl.data.loaders import load as load_dataset

    started = time.perf_counter()
    base = finetune or FinetuneConfig()
    out.mkdir(parents=True, exist_ok=True)
    data = load_dataset(dataset_spec or task, task=task)
    timings: dict[str, float] = {}
    runs: list[dict[str, Any]] = []
    for seed in seeds:
        offline_dir = out / "runs" / f"doctor-s{seed}"
        config = preset(
            preset_name,
            task=task,
            method="doctor",
            seed=seed,
            discount=discount,
            dataset=dataset_spec,
            **offline_overrides,
        )
        timings[f"offline s{seed}"] = round(train_or_reuse(config, offline_dir, data, progress), 1)
        for rule in explore:
            run_dir = out / "runs" / f"doctor-s{seed}-{rule}"
            ft_config = FinetuneConfig(**{**base.to_dict(), "explore": rule, "seed": seed})
            tick = time.perf_counter()
            if not _finished(run_dir, ft_config):
                tuner = FineTuner(offline_dir, run_dir, ft_config, dataset=data, progress=progress)
                tuner.run(resume=latest_checkpoint(run_dir) is not None)
            timings[f"finetune s{seed} {rule}"] = round(time.perf_counter() - tick, 1)
            episodes = read_csv(run_dir / "episodes.csv")
            runs.append(
                {
                    "seed": seed,
                    "explore": rule,
                    "run": str(run_dir),
                    "evaluations": read_csv(run_dir / "evaluations.csv"),
                    "episodes": [
                        {k: row[k] for k in ("episode", "env_steps", "return", "length")}
                        for row in episodes
                    ],
                    "wall_s": round(float(episodes[-1]["wall_s"]), 1) if episodes else 0.0,
                    "finetune": read_json_object(run_dir / "finetune.json"),
                }
            )
    first = runs[0]["finetune"]
    summary = {
        "task": task,
        "preset": preset_name,
        "seeds": list(seeds),
        "explore": list(explore),
        "finetune_config": base.to_dict(),
        "report_at": list(report_at),
        "dataset": first["dataset"],
        "exploration_target": first["exploration_target"],
        "evaluation_target": first["evaluation_target"],
        "command": command,
        "runs": runs,
        "table": table(runs, explore, report_at),
        "timings_s": timings,
        "wall_s": round(time.perf_counter() - started, 1),
        "code_version": code_version(),
        "package_versions": package_versions(),
    }
    write_json(out / "online.json", summary)
    write_text_atomic(out / "online.md", format_report(summary))
    plot(summary, out / "online.png")
    return summary


def score_at(evaluations: Sequence[dict[str, Any]], budget: int) -> dict[str, Any] | None:
    """The first evaluation at or after ``budget`` environment steps (None if the run
    stopped before it)."""
    for row in evaluations:
        if int(row["env_steps"]) >= budget:
            return dict(row)
    return None


def table(
    runs: Sequence[dict[str, Any]], explore: Sequence[str], report_at: Sequence[int]
) -> list[dict[str, Any]]:
    """One row per (exploration rule, budget): before / after normalised score and
    return, mean ± std over seeds (``None`` where no seed reached the budget)."""
    rows = []
    for rule in explore:
        mine = [r for r in runs if r["explore"] == rule]
        for budget in report_at:
            pairs = [(r["evaluations"][0], score_at(r["evaluations"], budget)) for r in mine]
            reached = [(b, a) for b, a in pairs if a is not None]
            row: dict[str, Any] = {"explore": rule, "budget": budget, "seeds": len(reached)}
            if reached:
                for when, index in (("before", 0), ("after", 1)):
                    for key in ("normalized_mean", "return_mean"):
                        values = np.array([float(pair[index][key]) for pair in reached])
                        row[f"{when}_{key}"] = round(float(values.mean()), 3)
                        row[f"{when}_{key}_std"] = round(float(values.std()), 3)
                row["after_env_steps"] = [int(a["env_steps"]) for _, a in reached]
                delta = [
                    float(a["normalized_mean"]) - float(b["normalized_mean"]) for b, a in reached
                ]
                row["delta_normalized_mean"] = round(float(np.mean(delta)), 3)
            rows.append(row)
    return rows


def _k(steps: int) -> str:
    return f"{steps // 1000}k" if steps % 1000 == 0 else str(steps)


def format_report(summary: dict[str, Any]) -> str:
    budgets = summary["report_at"]
    header = "| exploration | " + " | ".join(_k(b) for b in budgets) + " |"
    lines = [
        f"Online fine-tuning on {summary['task']} ({summary['preset']} preset, seeds "
        f"{summary['seeds']}): normalised score before → after (Δ), mean ± std over seeds; "
        f"evaluation: double check in alignment mode at target "
        f"{summary['evaluation_target']:.1f}, {summary['finetune_config']['eval_episodes']} "
        "episodes.",
        "",
        header,
        "|" + "---|" * (len(budgets) + 1),
    ]
    for rule in summary["explore"]:
        cells = []
        for budget in budgets:
            row = next(
                r for r in summary["table"] if r["explore"] == rule and r["budget"] == budget
            )
            if not row["seeds"]:
                cells.append("not run")
                continue
            cells.append(
                f"{row['before_normalized_mean']:.1f} → {row['after_normalized_mean']:.1f} "
                f"± {row['after_normalized_mean_std']:.1f} ({row['delta_normalized_mean']:+.1f})"
            )
        lines.append(f"| {EXPLORE_LABELS.get(rule, rule)} | " + " | ".join(cells) + " |")
    lines += ["", "Raw returns (mean ± std over seeds):", ""]
    lines += [
        "| exploration | budget | before | after | after at env steps |",
        "|---|---|---|---|---|",
    ]
    for row in summary["table"]:
        if not row["seeds"]:
            continue
        lines.append(
            f"| {row['explore']} | {_k(row['budget'])} | {row['before_return_mean']:.1f} "
            f"± {row['before_return_mean_std']:.1f} | {row['after_return_mean']:.1f} "
            f"± {row['after_return_mean_std']:.1f} | {row['after_env_steps']} |"
        )
    dataset, ft = summary["dataset"], summary["finetune_config"]
    lines += [
        "",
        f"Dataset `{dataset.get('spec')}`, content hash `{str(dataset.get('content_hash'))[:12]}`; "
        f"exploration target {summary['exploration_target']:.1f} (δ = "
        f"{ft['window_factor']:g} × target, β = {ft['beta']:g}, N = {ft['num_candidates']}); "
        f"code {summary['code_version']}; wall {summary['wall_s']:.0f} s this call.",
    ]
    if summary.get("command"):
        lines += ["", f"Command: `{summary['command']}`"]
    return "\n".join(lines) + "\n"


def plot(summary: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    for color, rule in zip(("C0", "C1", "C2"), summary["explore"], strict=False):
        mine = [r for r in summary["runs"] if r["explore"] == rule]
        count = min(len(r["evaluations"]) for r in mine)
        steps = np.array([[e["env_steps"] for e in r["evaluations"][:count]] for r in mine])
        scores = np.array([[e["normalized_mean"] for e in r["evaluations"][:count]] for r in mine])
        x, mean, std = steps.mean(0), scores.mean(0), scores.std(0)
        left.plot(x, mean, marker="o", color=color, label=EXPLORE_LABELS.get(rule, rule))
        left.fill_between(x, mean - std, mean + std, color=color, alpha=0.2)
        for r in mine:
            ep_steps = np.array([e["env_steps"] for e in r["episodes"]])
            ep_returns = np.array([e["return"] for e in r["episodes"]], dtype=float)
            window = min(5, len(ep_returns)) or 1
            smooth = np.convolve(ep_returns, np.ones(window) / window, mode="valid")
            right.plot(ep_steps[window - 1 :], smooth, color=color, alpha=0.7)
    left.set_xlabel("environment steps")
    left.set_ylabel("normalised score (evaluation)")
    left.set_title("evaluation, mean ± std over seeds")
    left.legend(fontsize=7)
    right.set_xlabel("environment steps")
    right.set_ylabel("exploration episode return (5-episode mean)")
    right.set_title("exploration episodes, one line per seed")
    dataset = summary["dataset"]
    fig.suptitle(
        f"{summary['task']} online fine-tuning ({summary['preset']}); data "
        f"{str(dataset.get('content_hash'))[:12]}; seeds {summary['seeds']}; "
        f"code {summary['code_version']}",
        fontsize=8,
    )
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
