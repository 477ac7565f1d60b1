"""Latency of one double-check step (all candidates of all environments in one batch).

    python -m benchmarks.perf.double_check [--widths 512 128] [--envs 1] [--repeats 5]

A fresh model at the current step p = K − 1 (the full window): one reconstruction
pass over E·N windows, one value pass over E, the q of every candidate and the
selection. Writes docs/results/perf/perf_double_check.json and regenerates perf.md.
"""

from __future__ import annotations

import argparse
import functools
import json
from pathlib import Path

import numpy as np
import torch

from benchmarks.perf.common import RESULTS, MatmulShapes, floor_seconds, publish, timed
from doctor_rl.config import ModelConfig
from doctor_rl.data.normalization import Normalization
from doctor_rl.doctor.double_check import BatchedDoctorPolicy, DoubleCheckConfig
from doctor_rl.doctor.network import Doctor


def one_step(
    policy: BatchedDoctorPolicy, rng: np.random.Generator, envs: int, obs_dim: int
) -> None:
    policy.act(rng.normal(size=(envs, obs_dim)))
    # Stay at p = K − 1 without growing the history.
    policy.states.pop()
    policy.actions.pop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--widths", nargs="+", type=int, default=[512, 128])
    parser.add_argument("--envs", type=int, default=1)
    parser.add_argument("--context", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--candidates", nargs="+", type=int, default=[1, 10, 100, 300])
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"])
    parser.add_argument("--out", type=Path, default=RESULTS / "perf_double_check.json")
    args = parser.parse_args()
    obs_dim, act_dim, k = 11, 3, args.context
    norm = Normalization([0.0] * obs_dim, [1.0] * obs_dim, 1.0, 0.0, 1.0, 0.5)
    rows = []
    for width in args.widths:
        doctor = Doctor(
            obs_dim, act_dim, k, ModelConfig(width=width, value_width=width), "causal"
        ).eval()
        for bf16 in (p == "bf16" for p in args.precisions):
            for n in args.candidates:
                policy = BatchedDoctorPolicy(
                    doctor,
                    norm,
                    0.99,
                    np.ones(args.envs),
                    DoubleCheckConfig(num_candidates=n, bf16=bf16),
                    seed=0,
                )
                rng = np.random.default_rng(0)
                for _ in range(k - 1):  # fill the window
                    policy.act(rng.normal(size=(args.envs, obs_dim)))
                    policy.observe(np.zeros(args.envs))

                step = functools.partial(one_step, policy, rng, args.envs, obs_dim)

                step()
                latency = timed(step, repeats=args.repeats)
                # PyTorch's fused inference kernel for transformer layers hides its matrix
                # products from FLOP counting: count (not time) with it switched off.
                torch.backends.mha.set_fastpath_enabled(False)
                with MatmulShapes() as recorder:
                    step()
                from torch.utils.flop_counter import FlopCounterMode

                with FlopCounterMode(display=False) as counter:
                    step()
                torch.backends.mha.set_fastpath_enabled(True)
                _, floor_s = floor_seconds(
                    recorder.shapes, torch.bfloat16 if bf16 else torch.float32
                )
                row = {
                    "width": width,
                    "envs": args.envs,
                    "num_candidates": n,
                    "precision": "bf16" if bf16 else "fp32",
                    "latency_s": latency,
                    "gflop": counter.get_total_flops() / 1e9,
                    "floor_s": floor_s,
                    "fraction": floor_s / latency,
                }
                print(json.dumps(row), flush=True)
                rows.append(row)
    publish(args.out, rows)


if __name__ == "__main__":
    torch.manual_seed(0)
    with torch.no_grad():
        main()
