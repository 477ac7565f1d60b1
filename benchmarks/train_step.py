"""Training-step throughput at the ``paper`` and ``cpu`` presets, fp32 and bf16.

    python benchmarks/train_step.py [--repeats 3] [--presets paper cpu]

A fresh model on synthetic windows of the task's sizes (the step's cost does not
depend on the data): one full step (reconstruction pass, value pass, EMA-target
pass, backward, both optimizers, EMA update). Writes docs/results/perf_train_step.json
and regenerates docs/results/perf.md. Run on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _perf import RESULTS, MatmulShapes, bf16_floor_seconds, machine, timed, write_report
from doctor_rl.config import preset
from doctor_rl.data.dataset import Episode, EpisodeDataset
from doctor_rl.files import write_json
from doctor_rl.provenance import code_version
from doctor_rl.tasks import get_task
from doctor_rl.train import Trainer


def synthetic(task: str, episodes: int = 50, length: int = 200) -> EpisodeDataset:
    spec = get_task(task)
    rng = np.random.default_rng(0)
    eps = []
    for _ in range(episodes):
        trunc = np.zeros(length, bool)
        trunc[-1] = True
        eps.append(
            Episode(
                rng.normal(size=(length, spec.obs_dim)).astype(np.float32),
                rng.uniform(-1, 1, (length, spec.act_dim)).astype(np.float32),
                rng.normal(size=length).astype(np.float32),
                np.zeros(length, bool),
                trunc,
                rng.normal(size=spec.obs_dim).astype(np.float32),
            )
        )
    return EpisodeDataset.from_episodes(eps, source="synthetic")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--presets", nargs="+", default=["paper", "cpu"])
    args = parser.parse_args()
    rows = []
    for name, task in (("paper", "hopper-medium"), ("cpu", "maze2d-umaze")):
        if name not in args.presets:
            continue
        dataset = synthetic(task)
        for bf16 in (False, True):
            config = preset(name, task=task, bf16=bf16)
            trainer = Trainer(config, Path("/nonexistent"), dataset=dataset, progress=False)
            trainer.train_step()
            with MatmulShapes() as recorder:
                trainer.train_step()
            from torch.utils.flop_counter import FlopCounterMode

            with FlopCounterMode(display=False) as counter:
                trainer.train_step()
            step_s = timed(trainer.train_step, repeats=args.repeats, warmup=0)
            flops = float(counter.get_total_flops())
            matmul_flops, floor_s = bf16_floor_seconds(recorder.shapes)
            row = {
                "preset": name,
                "task": task,
                "precision": "bf16" if bf16 else "fp32",
                "width": config.model.width,
                "batch": config.batch_size,
                "context": config.resolved_context(),
                "step_s": step_s,
                "samples_per_s": config.batch_size / step_s,
                "gflop": flops / 1e9,
                "tflops": flops / step_s / 1e12,
                "matmul_gflop": matmul_flops / 1e9,
                "floor_s": floor_s,
                "fraction": floor_s / step_s,
            }
            print(json.dumps(row), flush=True)
            rows.append(row)
    payload = {
        "command": "python benchmarks/train_step.py " + " ".join(sys.argv[1:]),
        "machine": machine(),
        "code_version": code_version(),
        "note": "mask = inference view at a random position (the costliest: most tokens visible)",
        "rows": rows,
    }
    write_json(RESULTS / "perf_train_step.json", payload)
    write_report()


if __name__ == "__main__":
    torch.manual_seed(0)
    main()
