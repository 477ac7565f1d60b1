"""Training-step time of Doctor, MTM and DT at the ``paper`` and ``cpu`` shapes, fp32 and
bf16, measured side by side in one run.

    python -m benchmarks.perf.train_step [--repeats 5] [--presets paper cpu] [--methods doctor mtm dt]

A fresh model per method on synthetic windows of the task's sizes (the step's cost does
not depend on the data's values): one full step each (Doctor: reconstruction pass, value
pass, EMA-target pass, backward, both optimizers, EMA update; MTM: reconstruction and
backward; DT: its causal pass and backward). The methods' steps are interleaved, round by
round, so a change in the machine's speed hits all of them alike; the table reports each
method's median and fastest step and the ratio Doctor / MTM of both (the fastest is the
one a busy neighbour hit least: this host's speed varies by 2–3× from minute to minute). The masks follow the same seeded
sequence for Doctor and MTM. Writes docs/results/perf/perf_train_step.json and regenerates
docs/results/perf/perf.md. Run on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from benchmarks.perf.common import RESULTS, MatmulShapes, floor_seconds, publish, timed
from doctor_rl.data.dataset import Episode, EpisodeDataset
from doctor_rl.doctor.model import sample_training_mask
from doctor_rl.methods import preset
from doctor_rl.tasks import get_task
from doctor_rl.train import Trainer, batch_to_tensors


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


SHAPES = (("paper", "hopper-medium"), ("cpu", "maze2d-umaze"), ("cpu", "hopper-medium"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--presets", nargs="+", default=["paper", "cpu"])
    parser.add_argument("--methods", nargs="+", default=["doctor", "mtm", "dt"])
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"])
    parser.add_argument("--out", type=Path, default=RESULTS / "perf_train_step.json")
    parser.add_argument(
        "--no-passes", action="store_true", help="skip the per-pass table (older code)"
    )
    args = parser.parse_args()
    from torch.utils.flop_counter import FlopCounterMode

    rows = []
    passes_rows: list[dict[str, object]] = []
    for name, task in SHAPES:
        if name not in args.presets:
            continue
        dataset = synthetic(task)
        for precision in args.precisions:
            trainers = {}
            for method in args.methods:
                config = preset(name, task=task, method=method, bf16=precision == "bf16")
                trainer = Trainer(config, Path("/nonexistent"), dataset=dataset, progress=False)
                trainer.train_step()  # warm-up
                with MatmulShapes() as recorder:
                    trainer.train_step()
                with FlopCounterMode(display=False) as counter:
                    trainer.train_step()
                trainers[method] = (trainer, recorder.shapes, float(counter.get_total_flops()))
            times: dict[str, list[float]] = {m: [] for m in trainers}
            for _ in range(args.repeats):  # interleaved rounds
                for method, (trainer, _, _) in trainers.items():
                    times[method].append(timed(trainer.train_step, repeats=1, warmup=0))
            if "doctor" in trainers and "mtm" in trainers and not args.no_passes:
                passes_rows.append(
                    {"preset": name, "task": task, "precision": precision}
                    | passes(trainers["doctor"][0], trainers["mtm"][0], args.repeats)
                )
            for method, (trainer, shapes, flops) in trainers.items():
                config = trainer.config
                step_s = float(np.median(times[method]))
                fastest = float(np.min(times[method]))  # least hit by a busy neighbour
                matmul_flops, floor_s = floor_seconds(
                    shapes, torch.bfloat16 if precision == "bf16" else torch.float32
                )
                row = {
                    "preset": name,
                    "task": task,
                    "method": method,
                    "precision": precision,
                    "width": config.model.width,
                    "batch": config.batch_size,
                    "context": config.resolved_context(),
                    "step_s": step_s,
                    "step_s_min": fastest,
                    "step_s_all": [round(t, 4) for t in times[method]],
                    "samples_per_s": config.batch_size / step_s,
                    "gflop": flops / 1e9,
                    "tflops": flops / step_s / 1e12,
                    "matmul_gflop": matmul_flops / 1e9,
                    "floor_s": floor_s,
                    "fraction": floor_s / step_s,
                }
                print(json.dumps(row), flush=True)
                rows.append(row)
    publish(
        args.out,
        rows,
        note="median of interleaved single steps; masks: each method's own seeded "
        "AUTO_MASK sequence (the same for Doctor and MTM)",
        doctor_over_mtm=ratios(rows),
        passes=passes_rows,
    )


def passes(doctor: Trainer, mtm: Trainer, repeats: int) -> dict[str, object]:
    """Where Doctor's step goes beyond MTM's: the reconstruction pass, the online value
    pass and the EMA target's value pass, each timed alone (forward, median of
    ``repeats``) with its GFLOP; a step's backward, optimizers and EMA are the rest.
    MTM's step is its reconstruction pass and the rest."""
    from torch.utils.flop_counter import FlopCounterMode

    config = doctor.config
    batch = batch_to_tensors(
        doctor.sampler.sample(config.batch_size), doctor.normalization, doctor.device
    )
    visible = torch.from_numpy(
        sample_training_mask(
            np.random.default_rng(0), doctor.context, config.mask_ratios, config.mask_mode_weights
        )
    )
    inputs = batch["returns_to_go"], batch["states"], batch["actions"], batch["timesteps"]
    model = doctor.model.transformer  # type: ignore[union-attr]
    assert doctor.target is not None
    target = doctor.target.transformer

    def recon() -> object:
        return model(*inputs, visible)

    def value() -> object:
        return model.value_latents(*inputs[1:])

    def bootstrap() -> object:
        with torch.no_grad():
            return target.value_latents(*inputs[1:])

    out: dict[str, object] = {}
    doctor.model.train()
    for part, fn in (("recon", recon), ("value", value), ("target", bootstrap)):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=config.runtime.bf16):
            with FlopCounterMode(display=False) as counter:
                fn()
            out[f"{part}_gflop"] = counter.get_total_flops() / 1e9
            out[f"{part}_s"] = float(
                np.median([timed(fn, repeats=1, warmup=0) for _ in range(repeats)])
            )
    for name, trainer in (("doctor", doctor), ("mtm", mtm)):
        out[f"{name}_step_s"] = float(
            np.median([timed(trainer.train_step, repeats=1, warmup=0) for _ in range(repeats)])
        )
    return out


def ratios(rows: list[dict[str, object]]) -> list[dict[str, object]]:
    """Doctor's step time over MTM's at each shape and precision measured for both."""
    by = {(r["preset"], r["task"], r["precision"], r["method"]): r for r in rows}
    out = []
    for (name, task, precision, method), row in by.items():
        mtm = by.get((name, task, precision, "mtm"))
        if method == "doctor" and mtm is not None:
            ratio = float(row["step_s"]) / float(mtm["step_s"])  # type: ignore[arg-type]
            by_min = float(row["step_s_min"]) / float(mtm["step_s_min"])  # type: ignore[arg-type]
            out.append(
                {
                    "preset": name,
                    "task": task,
                    "precision": precision,
                    "ratio": ratio,
                    "ratio_of_fastest": by_min,
                }
            )
    return out


if __name__ == "__main__":
    torch.manual_seed(0)
    main()
