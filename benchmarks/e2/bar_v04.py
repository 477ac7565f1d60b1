"""E2 at 0.4: the table and issue 38's bar, from the seeds' alignment summaries.

Reads each variant's per-seed summaries (``cells/sN/VARIANT_alignment.json``, what
``save_cells.sh`` commits), and writes ``bar.json`` and ``bar.md`` beside them: per
variant and method, the mean and the seeds' std of our error inside / beyond the
support, RADT's error (7 percentile targets) and the band error (1.0–3.0 × the data's
best), the best return; then the bar's three checks (issue 38):

1. the double check's choice beats its random-choice control beyond the support by more
   than the seeds' std (the larger of the two);
2. Doctor's error beyond the support is below MTM's;
3. inside it, Doctor's is no worse than MTM's.

and the same comparisons for the levers of item 6 (DT with the double check against its
own random-choice control and against DT; the ordering term against Doctor and MTM),
each on the seeds both rows have.
A row with one seed has no std (``null``, shown as "—"), and a check that needs one says
``met: null`` (not enough seeds) rather than a verdict.

    python -m benchmarks.e2.bar_v04 [docs/results/e2_alignment/v04]
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path
from typing import Any

from doctor_rl.core.files import write_json, write_text_atomic
from doctor_rl.core.provenance import code_version

VARIANTS = {  # folder name in cells/sN/ → what the row is
    "align": "alignment (the paper's rule)",
    "random": "random choice among the same candidates",
    "max": "max mode (argmax q, the released code)",
    "order": "ordering term (item 6b)",
    "dtcheck": "DT with the double check (item 6a)",
    "dtcheck_random": "its random-choice control",
}
METRICS = ("error_inside", "error_beyond", "radt_error", "band_error", "best")


def _seed_rows(cells: Path) -> dict[tuple[str, str], dict[int, dict[str, float]]]:
    rows: dict[tuple[str, str], dict[int, dict[str, float]]] = {}
    for path in sorted(cells.glob("s*/*_alignment.json")):
        variant = path.name.removesuffix("_alignment.json")
        summary = json.loads(path.read_text())
        (seed,) = summary["seeds"]
        for group in summary["groups"]:
            metrics, literature = group["metrics"], group["literature"]
            rows.setdefault((variant, group["method"]), {})[seed] = {
                "error_inside": metrics["error_inside"],
                "error_beyond": metrics["error_beyond"],
                "radt_error": literature["radt_error"],
                "band_error": literature["band_error"],
                "best": metrics["best"],
                "dataset_hash": summary["base_dataset_hash"],
                "code_version": summary["code_version"],
            }
    return rows


def _stats(by_seed: dict[int, dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"seeds": sorted(by_seed)}
    for name in METRICS:
        values = [by_seed[s][name] for s in sorted(by_seed)]
        out[name] = {
            "mean": statistics.fmean(values),
            "std": statistics.pstdev(values) if len(values) > 1 else None,
            "by_seed": values,
        }
    out["code_versions"] = sorted({r["code_version"] for r in by_seed.values()})
    out["dataset_hashes"] = sorted({r["dataset_hash"] for r in by_seed.values()})
    return out


def _beats_control(choice: dict[str, Any], control: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for metric in ("error_beyond", "band_error"):
        gain = control[metric]["mean"] - choice[metric]["mean"]
        stds = [choice[metric]["std"], control[metric]["std"]]
        spread = None if None in stds else max(stds)
        out[metric] = {
            "random_minus_choice": gain,
            "seeds_std": spread,
            "met": None if spread is None else gain > spread,
        }
    return out


def _compare(a: dict[str, Any], b: dict[str, Any], names: tuple[str, str]) -> dict[str, Any]:
    """a against b on the seeds both have (a lever with fewer seeds is compared with the
    same seeds of the other row, not with its mean over more)."""
    common = [s for s in a["seeds"] if s in b["seeds"]]

    def mean(row: dict[str, Any], metric: str) -> float:
        by_seed = dict(zip(row["seeds"], row[metric]["by_seed"], strict=True))
        return statistics.fmean(by_seed[s] for s in common)

    out: dict[str, Any] = {}
    for metric in ("error_beyond", "band_error", "error_inside", "radt_error"):
        # beyond the support: strictly below; inside it: no worse (issue 38's wording)
        strict = metric in ("error_beyond", "band_error")
        x, y = mean(a, metric), mean(b, metric)
        below = x < y if strict else x <= y
        out[metric] = {
            names[0]: x,
            names[1]: y,
            "seeds": common,
            "met": below if len(common) > 1 else None,
        }
    return out


def _check(table: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Issue 38's bar (Doctor against its control and MTM), then the levers' comparisons."""

    def get(variant: str, method: str) -> dict[str, Any] | None:
        return table.get(f"{variant}/{method}")

    doctor, control, mtm = get("align", "doctor"), get("random", "doctor"), get("align", "mtm")
    dt, dt_check = get("align", "dt"), get("dtcheck", "dt_check")
    dt_check_random, order = get("dtcheck_random", "dt_check"), get("order", "doctor")
    checks: dict[str, Any] = {}

    def add(prefix: str, found: dict[str, Any], metrics: tuple[str, ...]) -> None:
        for metric in metrics:
            checks[f"{prefix} ({metric})"] = found[metric]

    beyond, inside = ("error_beyond", "band_error"), ("error_inside", "radt_error")
    if doctor and control:
        add("choice_beats_random_beyond", _beats_control(doctor, control), beyond)
    if doctor and mtm:
        found = _compare(doctor, mtm, ("doctor", "mtm"))
        add("doctor_below_mtm_beyond", found, beyond)
        add("doctor_no_worse_than_mtm_inside", found, inside)
    if dt_check and dt_check_random:
        found = _beats_control(dt_check, dt_check_random)
        add("lever 6a: dt_check choice beats its random control beyond", found, beyond)
    if dt_check and dt:
        found = _compare(dt_check, dt, ("dt_check", "dt"))
        add("lever 6a: dt_check below dt beyond", found, beyond)
        add("lever 6a: dt_check no worse than dt inside", found, inside)
    for name, other in (("doctor", doctor), ("mtm", mtm)):
        if order and other:
            found = _compare(order, other, ("order", name))
            add(f"lever 6b: order below {name} beyond", found, beyond)
            add(f"lever 6b: order no worse than {name} inside", found, inside)
    return checks


def _markdown(table: dict[str, dict[str, Any]], checks: dict[str, Any]) -> str:
    def cell(row: dict[str, Any], name: str, digits: int) -> str:
        std = row[name]["std"]
        spread = "—" if std is None else f"{std:.{digits}f}"
        return f"{row[name]['mean']:.{digits}f} ± {spread}"

    lines = [
        "| variant | method | seeds | error inside | error beyond | RADT error inside | "
        "band error beyond | best return |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key, row in table.items():
        variant, method = key.split("/")
        lines.append(
            f"| {VARIANTS.get(variant, variant)} | {method} | {len(row['seeds'])} | "
            f"{cell(row, 'error_inside', 3)} | {cell(row, 'error_beyond', 3)} | "
            f"{cell(row, 'radt_error', 1)} | {cell(row, 'band_error', 1)} | "
            f"{cell(row, 'best', 0)} |"
        )
    lines += ["", "| bar (issue 38), then the levers | numbers | met |", "|---|---|---|"]
    verdict = {True: "yes", False: "no", None: "not enough seeds"}

    def show(v: Any) -> str:
        if isinstance(v, list):
            return ",".join(map(str, v))
        return "—" if v is None else f"{v:.3f}"

    for name, check in checks.items():
        numbers = ", ".join(f"{k} {show(v)}" for k, v in check.items() if k != "met")
        lines.append(f"| {name} | {numbers} | {verdict[check['met']]} |")
    return "\n".join(lines) + "\n"


def main(folder: Path) -> None:
    rows = _seed_rows(folder / "cells")
    order = {v: i for i, v in enumerate(VARIANTS)}
    keys = sorted(rows, key=lambda k: (order.get(k[0], len(order)), k[1] != "doctor", k[1]))
    table = {f"{variant}/{method}": _stats(rows[(variant, method)]) for variant, method in keys}
    checks = _check(table)
    record = {
        "command": "python -m benchmarks.e2.bar_v04 " + str(folder),
        "code_version": code_version(),
        "about": __doc__.split("\n\n")[1].replace("\n", " ") if __doc__ else "",
        "rows": table,
        "bar": checks,
    }
    write_json(folder / "bar.json", record)
    text = _markdown(table, checks)
    write_text_atomic(folder / "bar.md", "# E2 at 0.4: the table and issue 38's bar\n\n" + text)
    print(text)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("docs/results/e2_alignment/v04"))
