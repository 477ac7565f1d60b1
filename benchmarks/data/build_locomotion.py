"""Build a robot's five D4RL-style datasets at D4RL sizes and record what each cost.

    MINARI_DATASETS_PATH=/path/to/minari python -m benchmarks.data.build_locomotion --robot hopper

Runs, each as a fresh ``doctor-rl data build`` process into the Minari folder named by
``MINARI_DATASETS_PATH`` (default ``~/.minari/datasets``): medium-replay (which trains the
behaviour agent first, so it carries the training time), medium, expert, medium-expert
(reusing medium and expert) and random. A dataset that already exists is not rebuilt;
its row is kept from the previous result file. Interrupted? Run the same command: the
behaviour agent resumes from its last checkpoint. Results, with wall times, return
statistics and content hashes, go to ``docs/results/datasets/build_locomotion_<robot>.json``.
Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from typing import Any

from benchmarks.paths import DATASETS
from doctor_rl.core.files import write_json
from doctor_rl.core.provenance import code_version, package_versions
from doctor_rl.data import minari_io
from doctor_rl.data.behaviour import BEHAVIOUR_RECIPES, behaviour_dir
from doctor_rl.tasks import get_task

ORDER = ("medium-replay", "medium", "expert", "medium-expert", "random")


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "doctor_rl.cli", *args]


def info(task: str) -> dict[str, Any]:
    out = subprocess.run(
        cli("data", "info", task, "--json"), check=True, capture_output=True, text=True
    ).stdout
    payload: dict[str, Any] = json.loads(out[out.index("{") :])
    return payload


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="hopper", choices=sorted(BEHAVIOUR_RECIPES))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    out = DATASETS / f"build_locomotion_{args.robot}.json"
    previous = {r["task"]: r for r in json.loads(out.read_text())["rows"]} if out.exists() else {}
    rows = []
    for kind in ORDER:
        task = f"{args.robot}-{kind}"
        if minari_io.is_local(get_task(task).local_dataset_id):
            row = previous.get(task) or {"task": task, "note": "built before this script ran"}
            row.update({k: v for k, v in info(task).items() if k != "source"})
        else:
            command = cli("data", "build", task, "--seed", str(args.seed))
            started = time.perf_counter()
            subprocess.run(command, check=True)
            wall = time.perf_counter() - started
            peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
            row = {
                "task": task,
                "command": " ".join(["doctor-rl", *command[3:]]),
                "wall_s": round(wall, 1),
                "peak_rss_mib_so_far": round(peak, 1),
                **{k: v for k, v in info(task).items() if k != "source"},
            }
        print(json.dumps(row), flush=True)
        rows.append(row)
        evaluations = behaviour_dir(args.robot, args.seed) / "evaluations.csv"
        payload = {
            "command": f"python -m benchmarks.data.build_locomotion --robot {args.robot} "
            f"--seed {args.seed}",
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, "
            f"Python {platform.python_version()}",
            "code_version": code_version(),
            "package_versions": package_versions(),
            "behaviour_recipe": BEHAVIOUR_RECIPES[args.robot].to_json(),
            "behaviour_evaluations_csv": evaluations.read_text() if evaluations.is_file() else "",
            "rows": rows,
        }
        write_json(out, payload)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
