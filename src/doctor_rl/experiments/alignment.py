"""Return alignment (paper Fig. 1, 3, 4, 5; METHOD.md §8: E2, E3, E4).

For each method and seed: train (or reuse a finished run in the output folder;
an interrupted one resumes), then evaluate over a grid of target returns from the
dataset's low end to ``target_max_factor`` × its max. Writes into ``out``:

- ``alignment.json``: every (remove_top, method, N, seed, target, episode) return,
  the metrics, the dataset hashes, commands and wall times;
- ``alignment.png`` (and ``alignment_N.png`` for E4): achieved vs target per method,
  mean ± std over seeds, the ideal diagonal, a vertical line at the dataset's max;
- ``alignment.md``: per method, mean |achieved − target| / the dataset's return
  range inside and beyond its support, Spearman's rank correlation, best return.

``grid_kind="literature"`` evaluates instead at the grid the return-alignment literature
reports (RADT, TMLR 2025): 7 targets from the 5th to the 95th percentile of the data's
episode returns, and a band at 1.0–3.0 × its best (paper Fig. 5); each group then also
gets RADT's error, |mean achieved − target| × 100 / (D4RL reference max − min),
averaged over each part's targets and over seeds (``literature``).

Alignment compares returns in the units of the return token; by default runs use
``discount = 1`` so those are plain episode returns (METHOD.md §2).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from doctor_rl.config import Method
from doctor_rl.core.files import write_json
from doctor_rl.core.provenance import code_version
from doctor_rl.core.records import read_json_object, require_keys
from doctor_rl.experiments.metrics import alignment_metrics, literature_grid, literature_metrics
from doctor_rl.methods import get_method, preset
from doctor_rl.tasks import get_task
from doctor_rl.train import train_or_reuse


def run_alignment(
    task: str,
    methods: Sequence[Method],
    seeds: Sequence[int],
    out: Path,
    *,
    preset_name: str = "cpu",
    dataset_spec: str | None = None,
    targets: Sequence[float] | None = None,
    grid_kind: str = "linear",
    num_targets: int = 8,
    target_max_factor: float = 1.5,
    remove_top: Sequence[float] = (0.0,),
    num_candidates: Sequence[int] = (64,),
    return_window_fraction: float = 0.5,
    selection_mode: str = "alignment",
    target_offset: float = 0.0,
    candidate_history: str = "current",
    bf16: bool = False,
    episodes: int = 10,
    discount: float = 1.0,
    progress: bool = True,
    command: str = "",
    **overrides: Any,
) -> dict[str, Any]:
    from doctor_rl.agent import load
    from doctor_rl.data.loaders import load as load_dataset
    from doctor_rl.doctor.double_check import DoubleCheckConfig
    from doctor_rl.evaluate import evaluate_targets
    from doctor_rl.experiments.controls import selection_mode as mode_for

    mode = mode_for(selection_mode, target_offset)
    for target in targets or ():  # before anything is trained
        get_task(task).check_target_return(target, "--targets item")
    for method in methods:  # a setting a method would ignore, refused before any training
        config = preset(preset_name, task=task, method=method, discount=discount, **overrides)
        get_method(method).check_config(config)
    started = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    base = load_dataset(dataset_spec or task, task=task)
    records: list[dict[str, Any]] = []
    groups: list[dict[str, Any]] = []
    timings: dict[str, float] = {}
    for fraction in remove_top:
        data = base.drop_top_fraction(fraction) if fraction > 0 else base
        returns = data.episode_returns(discount)
        data_min, data_max = float(returns.min()), float(returns.max())
        kinds: list[str] | None = None
        if grid_kind == "literature":
            grid, kinds = literature_grid(returns)
        elif targets is not None:
            grid = list(targets)
        else:
            grid = np.linspace(data_min, target_max_factor * data_max, num_targets).tolist()
        for method in methods:
            for n in num_candidates if get_method(method).value_head else [1]:
                per_seed = []
                value_checks: list[dict[str, float]] = []
                for seed in seeds:
                    tag = f"{method}-top{round(100 * fraction)}-s{seed}"
                    run_dir = out / "runs" / tag
                    config = preset(
                        preset_name,
                        task=task,
                        method=method,
                        seed=seed,
                        discount=discount,
                        dataset=dataset_spec,
                        **overrides,
                    )
                    timings[f"train {tag}"] = round(
                        train_or_reuse(config, run_dir, data, progress), 1
                    )
                    agent = load(run_dir)
                    check = replace(
                        DoubleCheckConfig(),
                        num_candidates=n,
                        return_window_fraction=return_window_fraction,
                        mode=mode,
                        candidate_history=candidate_history,
                        bf16=bf16,
                    )
                    # δ and the mode only matter to the double check (N > 1): name the
                    # cache by them then.
                    cache_tag = f"_delta{return_window_fraction:g}" if n > 1 else ""
                    if n > 1 and selection_mode != "alignment":
                        cache_tag += f"_{check.mode}"
                    if n > 1 and candidate_history != "current":
                        cache_tag += f"_{candidate_history}"
                    if not bf16:
                        cache_tag += "_fp32"
                    elif n > 1:  # bf16 proposals, fp32 q (older caches: bf16 q, no tag)
                        cache_tag += "_q32"
                    if episodes != 10:  # (10, the default, keeps the older cache names)
                        cache_tag += f"_ep{episodes}"
                    summary_path = run_dir / "train_summary.json"
                    if summary_path.exists():
                        calibration = read_json_object(summary_path).get("value_check")
                        if calibration:
                            value_checks.append(calibration)
                    paths = {
                        target: run_dir / "eval" / f"align_N{n}{cache_tag}_target{target:.4f}.json"
                        for target in grid
                    }
                    missing = [t for t in grid if not paths[t].exists()]
                    if missing:  # every missing target in one lockstep batch
                        results = evaluate_targets(
                            agent,
                            missing,
                            episodes=episodes,
                            seed=seed,
                            double_check=check,
                            progress=progress,
                        )
                        for result in results:
                            result.save(paths[result.target_return])
                    means = []
                    for target in grid:
                        payload = require_keys(
                            read_json_object(paths[target]), paths[target], "discounted_returns"
                        )
                        achieved = payload["discounted_returns"]
                        means.append(float(np.mean(achieved)))
                        for episode, value in enumerate(achieved):
                            records.append(
                                {
                                    "remove_top": fraction,
                                    "method": method,
                                    "num_candidates": n,
                                    "seed": seed,
                                    "target": target,
                                    "episode": episode,
                                    "return": value,
                                }
                            )
                    per_seed.append(means)
                achieved_by_seed = np.array(per_seed)  # (seeds, targets)
                mean = achieved_by_seed.mean(axis=0)
                groups.append(
                    {
                        "remove_top": fraction,
                        "method": method,
                        "num_candidates": n,
                        "targets": grid,
                        "achieved_mean": mean.tolist(),
                        "achieved_std": achieved_by_seed.std(axis=0).tolist(),
                        "data_min": data_min,
                        "data_max": data_max,
                        "dataset_hash": data.content_hash(),
                        "metrics": alignment_metrics(grid, mean, data_min, data_max),
                        "value_check": _mean_checks(value_checks),
                        **literature_group(task, kinds, grid, achieved_by_seed),
                    }
                )
    summary = {
        "task": task,
        "methods": list(methods),
        "seeds": list(seeds),
        "preset": preset_name,
        "discount": discount,
        "episodes": episodes,
        "remove_top": list(remove_top),
        "grid": grid_kind,
        "num_candidates": list(num_candidates),
        "return_window_fraction": return_window_fraction,
        "selection_mode": selection_mode,
        "target_offset": target_offset,
        "candidate_history": candidate_history,
        "bf16": bf16,
        "base_dataset_hash": base.content_hash(),
        "base_dataset_source": base.source,
        "command": command,
        "code_version": code_version(),
        "wall_s": round(time.perf_counter() - started, 1),
        "timings_s": timings,
        "groups": groups,
        "records": records,
    }
    write_json(out / "alignment.json", summary)
    (out / "alignment.md").write_text(format_report(summary) + "\n")
    plot_alignment(summary, out)
    return summary


def literature_group(
    task: str, kinds: list[str] | None, grid: Sequence[float], achieved_by_seed: Any
) -> dict[str, Any]:
    """A group's ``target_kinds`` and RADT-style ``literature`` metrics on the task's D4RL
    reference scores (nothing for a grid of another kind)."""
    if kinds is None:
        return {}
    reference = get_task(task).reference("d4rl")
    metrics = literature_metrics(
        kinds, grid, achieved_by_seed, reference.min_score, reference.max_score
    )
    return {"target_kinds": kinds, "literature": metrics}


def _mean_checks(checks: list[dict[str, float]]) -> dict[str, float]:
    """The value-head calibration of a method's runs, averaged over seeds."""
    if not checks:
        return {}
    return {key: float(np.mean([c[key] for c in checks])) for key in checks[0]}


def _fmt(value: float) -> str:
    return "–" if np.isnan(value) else f"{value:.3f}"


def _choice(summary: dict[str, Any]) -> str:
    mode = str(summary.get("selection_mode", "alignment"))
    names = {
        "alignment": "argmin |q − R|",
        "max": "argmax q",
        "random": "uniform (ignores q)",
        "offset": f"the candidate asked for closest to R {summary.get('target_offset', 0.0):+g} "
        "(ignores q)",
    }
    return names.get(mode, mode)


def format_report(summary: dict[str, Any]) -> str:
    lines = [
        f"# Return alignment on {summary['task']}",
        "",
        f"Command: `{summary['command']}`  ",
        f"Preset {summary['preset']}, γ = {summary['discount']}, seeds {summary['seeds']}, "
        f"{summary['episodes']} episodes per target, "
        f"δ = {summary.get('return_window_fraction', 0.05):g} × data max (Doctor), "
        f"Doctor's choice: {_choice(summary)}, "
        f"candidate windows: {summary.get('candidate_history', 'current')} return tokens, "
        f"inference in {'bf16' if summary.get('bf16', True) else 'fp32'}, "
        f"code {summary['code_version']}, "
        f"wall {summary['wall_s']} s.  ",
        f"Dataset: {summary['base_dataset_source']}, sha256 {summary['base_dataset_hash'][:16]}…",
        "",
        "Error = mean |achieved − target| / (dataset max − min) over the targets inside "
        "(≤ dataset max) or beyond the data's support; ρ = Spearman(target, achieved); "
        "value ρ = Spearman(q of the data's actions, their return-to-go) on 2048 data "
        "windows (Doctor's value head; mean over seeds).",
        "",
        "| top removed | method | N | error inside | error beyond | ρ | best return | data max "
        "| value ρ |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for group in summary["groups"]:
        m = group["metrics"]
        lines.append(
            f"| {round(100 * group['remove_top'])}% | {group['method']} | "
            f"{group['num_candidates']} | "
            f"{_fmt(m['error_inside'])} | {_fmt(m['error_beyond'])} | {_fmt(m['spearman'])} | "
            f"{m['best']:.2f} | {group['data_max']:.2f} | "
            f"{_fmt(group.get('value_check', {}).get('spearman', float('nan')))} |"
        )
    literature = [g for g in summary["groups"] if "literature" in g]
    if literature:
        lines += [
            "",
            "RADT's error (TMLR 2025): |mean achieved − target| × 100 / (D4RL reference max − "
            "min), averaged over the 7 targets from the 5th to the 95th percentile of the data's "
            "episode returns (inside) or the band at 1.0–3.0 × its best (beyond), and over "
            "seeds; ± the seeds' std.",
            "",
            "| top removed | method | N | RADT error inside | band error beyond |",
            "|---|---|---|---|---|",
        ]
        for group in literature:
            m = group["literature"]
            lines.append(
                f"| {round(100 * group['remove_top'])}% | {group['method']} | "
                f"{group['num_candidates']} | "
                f"{m['radt_error']:.1f} ± {m['radt_error_seed_std']:.1f} | "
                f"{m['band_error']:.1f} ± {m['band_error_seed_std']:.1f} |"
            )
    return "\n".join(lines)


def plot_alignment(summary: dict[str, Any], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fractions = summary["remove_top"]
    fig, axes = plt.subplots(1, len(fractions), figsize=(5 * len(fractions), 4.5), squeeze=False)
    for ax, fraction in zip(axes[0], fractions, strict=True):
        groups = [g for g in summary["groups"] if g["remove_top"] == fraction]
        n_max = {
            g["method"]: max(h["num_candidates"] for h in groups if h["method"] == g["method"])
            for g in groups
        }
        top = 0.0
        for g in groups:
            if g["num_candidates"] != n_max[g["method"]]:  # the other N: the plot below
                continue
            t, m, s = (
                np.array(g["targets"]),
                np.array(g["achieved_mean"]),
                np.array(g["achieved_std"]),
            )
            label = g["method"] + (f" (N={g['num_candidates']})" if g["num_candidates"] > 1 else "")
            ax.plot(t, m, "o-", label=label)
            ax.fill_between(t, m - s, m + s, alpha=0.2)
            top = max(top, t.max(), (m + s).max())
        ax.plot([0, top], [0, top], "k--", lw=1, label="ideal")
        ax.axvline(groups[0]["data_max"], color="grey", ls=":", lw=1, label="dataset max")
        ax.set_title(f"{summary['task']}, top {round(100 * fraction)}% removed", fontsize=10)
        ax.set_xlabel(f"target return (γ={summary['discount']})")
        ax.set_ylabel("achieved return")
        ax.legend(fontsize=8)
    fig.text(
        0.01,
        0.01,
        f"{summary['base_dataset_hash'][:12]} · seeds {summary['seeds']} · "
        f"{summary['code_version']}",
        fontsize=6,
        color="grey",
    )
    fig.tight_layout()
    fig.savefig(out / "alignment.png", dpi=110)
    plt.close(fig)
    all_groups = summary["groups"]
    methods = list(dict.fromkeys(g["method"] for g in all_groups))
    several = [
        m for m in methods if len({g["num_candidates"] for g in all_groups if g["method"] == m}) > 1
    ]
    if several:  # E4: the method evaluated at several N
        doctor = [g for g in all_groups if g["method"] == several[0]]
        fig, ax = plt.subplots(figsize=(5.5, 4.5))
        for g in doctor:
            ax.plot(g["targets"], g["achieved_mean"], "o-", label=f"N={g['num_candidates']}")
        top = max(max(g["targets"]) for g in doctor)
        ax.plot([0, top], [0, top], "k--", lw=1, label="ideal")
        ax.set_xlabel("target return")
        ax.set_ylabel("achieved return")
        ax.set_title(f"{several[0]}, effect of N ({summary['task']})", fontsize=10)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "alignment_N.png", dpi=110)
        plt.close(fig)
