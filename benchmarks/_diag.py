"""The provenance every diagnostic of a trained run writes with its rows."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from doctor_rl.files import write_json
from doctor_rl.provenance import code_version


def write_run_result(out: str, run: str, agent: Any, started: float, **fields: Any) -> None:
    """Write ``fields`` to ``out`` (atomically) with the command that was run, the run's
    task, dataset record and config, the code version and the wall time since
    ``started`` (a ``time.perf_counter()``)."""
    script = Path(sys.argv[0]).name
    write_json(
        Path(out),
        {
            "command": f"python benchmarks/{script} " + " ".join(sys.argv[1:]),
            "run": str(run),
            "task": agent.task.name,
            "dataset": agent.dataset_record,
            "config": agent.config.to_dict(),
            **fields,
            "code_version": code_version(),
            "wall_s": round(time.perf_counter() - started, 1),
        },
    )
