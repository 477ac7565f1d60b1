"""Time and peak memory of Maze2D builds, written to docs/results/datasets/build_maze2d.json.

    python -m benchmarks.data.build_maze2d [--tasks maze2d-umaze] [--seed 0]

For each task: the full D4RL-size build (``doctor-rl data build TASK``) and the
quick ``--steps 100000`` one, each as a fresh ``doctor-rl`` process (so start-up,
the recipe, the Minari write and peak memory are all counted) into a temporary
Minari folder. Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.paths import DATASETS
from doctor_rl.core.files import write_json
from doctor_rl.core.provenance import code_version, package_versions
from doctor_rl.tasks import get_task

OUT = DATASETS / "build_maze2d.json"


def timed_build(task: str, steps: int | None, seed: int) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as root:
        env = {**os.environ, "MINARI_DATASETS_PATH": root}
        command = [
            sys.executable,
            "-m",
            "doctor_rl.cli",
            "data",
            "build",
            task,
            "--seed",
            str(seed),
            "--quiet",
        ]
        if steps is not None:
            command += ["--steps", str(steps)]
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        started = time.perf_counter()
        subprocess.run(command, env=env, check=True, capture_output=True, text=True)
        wall = time.perf_counter() - started
        peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        info = subprocess.run(
            [sys.executable, "-m", "doctor_rl.cli", "data", "info", task, "--json"],
            env=env,
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        payload = json.loads(info[info.index("{") :])
        size = sum(f.stat().st_size for f in Path(root).rglob("*") if f.is_file())
    return {
        "command": " ".join(["doctor-rl", *command[3:]]),
        "steps": payload["steps"],
        "episodes": payload["episodes"],
        "return_min": payload["return_min"],
        "return_mean": payload["return_mean"],
        "return_max": payload["return_max"],
        "content_hash": payload["content_hash"],
        "wall_s": round(wall, 2),
        # ru_maxrss of children is the largest child so far; each build is the largest here.
        "peak_rss_mib": round(max(peak_kib, before) / 1024, 1),
        "size_on_disk_mib": round(size / 2**20, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["maze2d-umaze"])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rows = []
    for task in args.tasks:
        for steps in (100_000, None):
            row = {"task": task, **timed_build(task, steps, args.seed)}
            print(json.dumps(row), flush=True)
            rows.append(row)
    payload = {
        "command": "python -m benchmarks.data.build_maze2d --tasks "
        + " ".join(args.tasks)
        + f" --seed {args.seed}",
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}",
        "code_version": code_version(),
        "package_versions": package_versions(),
        "targets": {
            "100k_steps_wall_s": 20,
            "full_umaze_wall_s": 90,
            "full_umaze_peak_rss_mib": 2048,
        },
        "default_steps": {t: get_task(t).default_build_steps for t in args.tasks},
        "rows": rows,
    }
    previous = json.loads(OUT.read_text())["rows"] if OUT.exists() else []
    kept = [r for r in previous if r["task"] not in args.tasks]
    payload["rows"] = kept + rows
    write_json(OUT, payload)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
