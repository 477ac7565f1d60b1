"""Where the benchmarks' result files go: one folder per purpose under docs/results/."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # the repository
RESULTS = ROOT / "docs" / "results"
DATASETS = RESULTS / "datasets"
PERF = RESULTS / "perf"
DIAGNOSTICS = RESULTS / "diagnostics"


def command_line() -> str:
    """How this benchmark was run, as a result file records it (``python -m
    benchmarks.perf.train_step --repeats 4``)."""
    import sys

    script = Path(sys.argv[0]).resolve()
    try:
        module = ".".join(script.relative_to(ROOT).with_suffix("").parts)
    except ValueError:
        module = script.stem
    return " ".join(["python", "-m", module, *sys.argv[1:]])
