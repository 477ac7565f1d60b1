"""Rebuild recorded datasets from scratch and compare their content hashes with the
recorded ones (doctor_rl/data/recorded_builds.py), in the portable build mode (``--native``:
the native one); ``--record`` writes a first row for a task with no hash in that mode.

    python -m benchmarks.data.check_build_hashes --tasks hopper-medium-replay,hopper-medium \
        --minari /tmp/fresh-minari

Each task is built by a fresh ``doctor-rl data build <task> --seed <seed>`` process into
``--minari`` (a folder that should start empty, so nothing is reused: the behaviour
agent is trained from scratch there too). Already built there? Its hash is read, not
rebuilt; an interrupted behaviour training resumes. Writes
``docs/results/datasets/build_hashes_check.json`` (or ``--out``): per task the recorded and the
rebuilt hash, whether they match, the behaviour agent's per-chunk evaluations beside
the recorded ones, and the installed versions of the data-changing packages. Rows an
earlier run wrote for other tasks or other package versions are kept, so one file can
hold the same task rebuilt under two MuJoCo versions.
Run it on an otherwise idle machine: Hopper takes about 25 min, Walker2d about 35.

``--emulate-cpu MODEL`` runs each portable build's child on an emulated CPU (QEMU user
mode, ``benchmarks/data/emulation.py``: e.g. ``Haswell-noTSX``, an Intel CPU with AVX2),
so a recorded hash can be checked against another CPU kind's code paths on this host;
the rows say so (``emulated_cpu``). Emulation is about ten times slower.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks.data.emulation import cpu_seen, qemu_prefix, qemu_version
from benchmarks.paths import DATASETS, ROOT
from doctor_rl.core.files import write_json
from doctor_rl.core.provenance import code_version, host_cpu
from doctor_rl.data.behaviour import BEHAVIOUR_RECIPES
from doctor_rl.data.locomotion import SHORT_REPLAY_STEPS
from doctor_rl.data.portable import portable_environment
from doctor_rl.data.recorded import (
    RECORDED_VERSIONS,
    differing,
    installed_versions,
    recorded_build,
)

CLI = (sys.executable, "-m", "doctor_rl.cli")


def _evaluations(text: str) -> list[dict[str, str]]:
    return [
        {k: row[k] for k in ("chunk", "return_mean", "return_std")}
        for row in csv.DictReader(io.StringIO(text))
    ]


def _recorded_evaluations(recorded: dict[str, Any], task: str) -> list[dict[str, str]] | None:
    """The behaviour agent's per-chunk evaluations the recorded build came with: a
    build_locomotion record keeps its CSV; a check record (the portable hashes) keeps, per
    task, the evaluations of the build it recorded. None where the record kept none."""
    if "behaviour_evaluations_csv" in recorded:
        return _evaluations(recorded["behaviour_evaluations_csv"])
    for row in recorded.get("rows", []):
        if row["task"] == task and "behaviour_evaluations" in row:
            found: list[dict[str, str]] = row["behaviour_evaluations"]["rebuilt"]
            return found
    return None


def _source_evaluations(source: Path, task: str) -> list[dict[str, str]] | None:
    """The recorded evaluations in ``source``, or None where no record exists yet (a
    robot's first recording, e.g. HalfCheetah's: it has no build_locomotion file)."""
    if not source.exists():
        return None
    return _recorded_evaluations(json.loads(source.read_text()), task)


def _emulated(model: str | None) -> dict[str, Any] | None:
    """The emulated CPU the builds run on, as the rows record it (None: this host's)."""
    if model is None:
        return None
    qemu_prefix(model)  # refuses a missing emulator or an unknown model before any build
    return {"model": model, "qemu": qemu_version(), "seen": cpu_seen(model)}


def _build_emulated(task: str, seed: int, model: str, env: dict[str, str]) -> None:
    """The portable build's child (``python -m doctor_rl.data.portable``, what ``data
    build`` starts) run on the emulated CPU itself: QEMU user mode would run a child that
    an emulated ``data build`` started natively."""
    arguments = json.dumps({"task_name": task, "seed": seed, "progress": False})
    done = subprocess.run(
        [*qemu_prefix(model), sys.executable, "-m", "doctor_rl.data.portable", arguments],
        env={**env, **portable_environment()},
        stdout=subprocess.PIPE,  # its progress and QEMU's notes go to stderr
        text=True,
        check=False,
    )
    if done.returncode != 0:
        last = (done.stdout.strip().splitlines() or ["(no message)"])[-1]
        raise SystemExit(f"{task}: the emulated ({model}) build exited {done.returncode}: {last}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="hopper-medium-replay,hopper-medium")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--minari", type=Path, required=True, help="a fresh Minari folder")
    parser.add_argument("--out", type=Path, default=DATASETS / "build_hashes_check.json")
    parser.add_argument(
        "--native", action="store_true", help="check native-mode builds (default: portable)"
    )
    parser.add_argument(
        "--record",
        action="store_true",
        help="a task with no recorded hash in this mode gets a row without a comparison "
        "(its first recording, for doctor_rl/data/recorded_builds.py)",
    )
    parser.add_argument(
        "--emulate-cpu",
        metavar="MODEL",
        help="build on this emulated CPU (qemu-x86_64 -cpu MODEL; portable builds of "
        "recorded hashes only)",
    )
    args = parser.parse_args()
    if args.emulate_cpu and (args.native or args.record):
        raise SystemExit(
            "--emulate-cpu checks recorded portable hashes: it takes neither --native nor "
            "--record (a first recording is made on a real CPU)"
        )
    emulated = _emulated(args.emulate_cpu)
    env = {**os.environ, "MINARI_DATASETS_PATH": str(args.minari / "datasets")}
    versions = installed_versions()
    # Rows of earlier runs with other package versions (or other tasks) are kept.
    previous = json.loads(args.out.read_text())["rows"] if args.out.exists() else []
    wanted = {t for t in args.tasks.split(",") if t}
    mode = "native" if args.native else "portable"
    # A row is replaced only by the same task, versions, mode and host CPU: one file can
    # hold a hash confirmed on two kinds of CPU.
    rows: list[dict[str, Any]] = [
        r
        for r in previous
        if r["task"] not in wanted
        or r["installed_versions"] != versions
        or r.get("build_mode", "native") != mode
        or r.get("host_cpu", host_cpu()) != host_cpu()
        or r.get("emulated_cpu") != emulated
    ]
    # The file gathers the rows of many runs: each row names the command, code version
    # and day that made it (rows written before 2026-12-24 have no such fields; their
    # commands are in docs/datasets.md), and the top level names the latest run.
    command = (
        "python -m benchmarks.data.check_build_hashes "
        f"--tasks {args.tasks} --seed {args.seed} --minari <fresh folder>"
        + (" --native" if args.native else "")
        + (f" --emulate-cpu {args.emulate_cpu}" if args.emulate_cpu else "")
        + (" --record" if args.record else "")
    )
    version = code_version()  # one per run: the rows' and the top level's
    for task in [t for t in args.tasks.split(",") if t]:
        build = recorded_build(task, args.seed, None, mode)
        if build is None and not args.record:
            raise SystemExit(
                f"--tasks: no recorded hash for a {mode} build of {task} with seed "
                f"{args.seed} (--record writes its first one)"
            )
        started = time.perf_counter()
        info = subprocess.run(
            [*CLI, "data", "info", task, "--json"],
            env=env,
            capture_output=True,
            text=True,
        )
        built_here = info.returncode != 0  # not built there yet
        if built_here and emulated:
            _build_emulated(task, args.seed, args.emulate_cpu, env)
        elif built_here:
            subprocess.run(
                [*CLI, "data", "build", task, "--quiet", "--seed", str(args.seed)]
                + (["--native"] if args.native else []),
                env=env,
                check=True,
            )
            info = subprocess.run(
                [*CLI, "data", "info", task, "--json"],
                env=env,
                capture_output=True,
                text=True,
                check=True,
            )
        found = json.loads(info.stdout[info.stdout.index("{") :])
        if found.get("build_mode") != mode:
            raise SystemExit(
                f"{task} in {args.minari} was built in the {found.get('build_mode')} mode, "
                f"not {mode}: use a fresh --minari folder"
            )
        row: dict[str, Any] = {
            "task": task,
            "seed": args.seed,
            "steps": found["steps"],
            "build_mode": mode,
            "host_cpu": found.get("host_cpu"),
            "emulated_cpu": emulated,
            "installed_versions": versions,
            "recorded_hash": None if build is None else build.content_hash,
            "recorded_in": None if build is None else build.source,
            "rebuilt_hash": found["content_hash"],
            "match": None if build is None else found["content_hash"] == build.content_hash,
            "differing_packages": {}
            if build is None
            else {
                name: {"recorded": want, "installed": got}
                for name, (want, got) in differing(versions, build).items()
            },
            # False: the folder held the dataset already (built by `doctor-rl data build`)
            "built_by_this_run": built_here,
            "wall_s": round(time.perf_counter() - started, 1),
            "command": command,
            "code_version": version,
            "date": time.strftime("%Y-%m-%d", time.gmtime()),
        }
        robot = task.split("-")[0]
        if not task.startswith("maze2d") and not task.endswith("-random"):
            folder = f"{robot}-seed{args.seed}"
            source = ROOT / (
                build.source if build else f"docs/results/datasets/build_locomotion_{robot}.json"
            )
            if task.endswith("short-replay"):
                # Its own short run: compared with the full run's first chunks, which the
                # same PPO and seed must reproduce evaluation for evaluation.
                steps = SHORT_REPLAY_STEPS[robot]
                folder += f"-budget{steps}-every{BEHAVIOUR_RECIPES[robot].checkpoint_every}"
                source = ROOT / f"docs/results/datasets/build_locomotion_{robot}.json"
            mine = args.minari / "doctor-rl-behaviour" / folder
            rebuilt = _evaluations((mine / "evaluations.csv").read_text())
            before = _source_evaluations(source, task)
            row["behaviour_evaluations"] = {
                "rebuilt": rebuilt,
                "recorded": None if before is None else before[: len(rebuilt)],
            }
        print(json.dumps({k: v for k, v in row.items() if k != "behaviour_evaluations"}))
        rows.append(row)
        write_json(
            args.out,
            {
                "command": command,  # the latest run's; each row names its own
                "machine": f"{platform.machine()}, {os.cpu_count()} cores, "
                f"Python {platform.python_version()}",
                "host_cpu": host_cpu(),
                "code_version": version,
                "recorded_versions": dict(RECORDED_VERSIONS),
                "rows": rows,
            },
        )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
