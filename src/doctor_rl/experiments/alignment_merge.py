"""Merge alignment runs made over disjoint seeds (``doctor-rl experiment alignment-merge``).

Seeds of one E2 grid are often run apart: on other days, machines or from other
checkpoints (``experiment alignment --first-seed``). Merging puts their records in one
``alignment.json`` and recomputes every group's mean, std and metrics over all the seeds,
exactly as one run over those seeds would. It refuses runs that differ in anything that
changes what a record means (task, dataset, γ, grid, episodes, the double check's
settings) or that share a seed, naming the file and the field.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from doctor_rl.core.files import write_json, write_text_atomic
from doctor_rl.core.records import read_json_object
from doctor_rl.experiments.alignment import format_report, literature_group, plot_alignment
from doctor_rl.experiments.metrics import alignment_metrics

# Fields every merged run must share: they fix what a record's return means.
SAME = (
    "task",
    "preset",
    "discount",
    "episodes",
    "remove_top",
    "grid",
    "num_candidates",
    "return_window_fraction",
    "selection_mode",
    "target_offset",
    "candidate_history",
    "bf16",
    "base_dataset_hash",
)
_GROUP_SAME = ("targets", "data_min", "data_max", "dataset_hash")


def _read(path: Path) -> dict[str, Any]:
    summary = read_json_object(path)
    summary.setdefault("grid", "linear")  # written since 0.4; before, every grid was linear
    for field in (*SAME, "methods", "seeds", "groups", "records", "code_version"):
        if field not in summary:
            raise ValueError(f"{path}: field {field!r} is missing (not an alignment.json?)")
    return summary


def _key(group: dict[str, Any]) -> tuple[float, str, int]:
    return (float(group["remove_top"]), str(group["method"]), int(group["num_candidates"]))


def merge_alignment(paths: Sequence[Path], out: Path, *, command: str = "") -> dict[str, Any]:
    """Merge the ``alignment.json`` files at ``paths`` into ``out`` (json, md, png)."""
    if len(paths) < 2:
        raise ValueError(f"give at least two alignment.json files to merge, got {len(paths)}")
    runs = [(path, _read(path)) for path in paths]
    first_path, first = runs[0]
    owner: dict[int, Path] = {}
    for path, summary in runs:
        for field in SAME:
            if summary[field] != first[field]:
                raise ValueError(
                    f"{path}: field {field!r} is {summary[field]!r}, "
                    f"but {first_path} has {first[field]!r}"
                )
        if sorted(summary["methods"]) != sorted(first["methods"]):
            raise ValueError(
                f"{path}: methods {summary['methods']} differ from {first_path}'s "
                f"{first['methods']}"
            )
        for seed in summary["seeds"]:
            if seed in owner:
                raise ValueError(f"seed {seed} is in both {owner[seed]} and {path}")
            owner[seed] = path
    base_groups = {_key(g): g for g in first["groups"]}
    for path, summary in runs[1:]:
        keys = {_key(g): g for g in summary["groups"]}
        if set(keys) != set(base_groups):
            raise ValueError(f"{path}: its groups {sorted(keys)} differ from {first_path}'s")
        for key, group in keys.items():
            for field in _GROUP_SAME:
                if group[field] != base_groups[key][field]:
                    raise ValueError(
                        f"{path}: group {key}, field {field!r} differs from {first_path}'s"
                    )
    records = [r for _, summary in runs for r in summary["records"]]
    seeds = sorted(owner)
    groups = []
    for key, base in base_groups.items():
        fraction, method, n = key
        mine = [
            r
            for r in records
            if (float(r["remove_top"]), r["method"], int(r["num_candidates"])) == key
        ]
        per_seed = []
        for seed in seeds:
            means = []
            for target in base["targets"]:
                returns = [r["return"] for r in mine if r["seed"] == seed and r["target"] == target]
                if not returns:
                    raise ValueError(
                        f"{owner[seed]}: no records for {method} (N={n}, top removed "
                        f"{fraction:g}), seed {seed}, target {target}"
                    )
                means.append(float(np.mean(returns)))
            per_seed.append(means)
        achieved = np.array(per_seed)
        checks = [
            (len(s["seeds"]), g.get("value_check") or {})
            for _, s in runs
            for g in s["groups"]
            if _key(g) == key
        ]
        value_check = {
            field: float(sum(w * c[field] for w, c in checks) / sum(w for w, _ in checks))
            for field in checks[0][1]
            if all(field in c for _, c in checks)
        }
        groups.append(
            {
                **{field: base[field] for field in ("remove_top", "method", "num_candidates")},
                "targets": base["targets"],
                "achieved_mean": achieved.mean(axis=0).tolist(),
                "achieved_std": achieved.std(axis=0).tolist(),
                **{field: base[field] for field in ("data_min", "data_max", "dataset_hash")},
                "metrics": alignment_metrics(
                    base["targets"], achieved.mean(axis=0), base["data_min"], base["data_max"]
                ),
                "value_check": value_check,
                **literature_group(
                    first["task"], base.get("target_kinds"), base["targets"], achieved
                ),
            }
        )
    versions = sorted({s["code_version"] for _, s in runs})
    summary = {
        **{field: first[field] for field in SAME},
        "methods": first["methods"],
        "seeds": seeds,
        "base_dataset_source": first.get("base_dataset_source", ""),
        "command": command,
        "code_version": "; ".join(versions),
        "wall_s": round(sum(float(s.get("wall_s", 0.0)) for _, s in runs), 1),
        "merged_from": [
            {
                "file": str(path),
                "seeds": s["seeds"],
                "command": s.get("command", ""),
                "code_version": s["code_version"],
            }
            for path, s in runs
        ],
        "groups": groups,
        "records": records,
    }
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "alignment.json", summary)
    write_text_atomic(out / "alignment.md", format_report(summary) + "\n")
    plot_alignment(summary, out)
    return summary
