"""E6: what Doctor costs next to MTM and DT (paper Table 6).

In one process, at one width (the preset's Doctor model; DT gets the same width,
depth and context so the comparison is like for like):

- time per training step (sampling, masking, forward, backward, optimizer) at batch
  2048 and at the preset's batch;
- time per inference step for one environment: Doctor with N = 300 and N = 1 (the
  double check's candidates and their value pass), MTM (one reconstruction pass, no
  value head), DT (one causal pass).

The data is synthetic (random episodes of the task's sizes): timing does not depend
on the numbers. Run it on an otherwise idle machine; the result records the machine
and thread count.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from doctor_rl.config import TrainConfig
from doctor_rl.core.files import write_json, write_text_atomic
from doctor_rl.core.provenance import code_version, package_versions
from doctor_rl.data.dataset import Episode, EpisodeDataset
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.experiments.benchmark import machine
from doctor_rl.methods import METHODS, get_method, preset
from doctor_rl.tasks import get_task


def synthetic_dataset(task: str, episodes: int = 8, length: int = 200) -> EpisodeDataset:
    """Random episodes with ``task``'s observation and action sizes."""
    spec = get_task(task)
    rng = np.random.default_rng(0)
    made = []
    for _ in range(episodes):
        truncations = np.zeros(length, dtype=bool)
        truncations[-1] = True
        made.append(
            Episode(
                observations=rng.normal(size=(length, spec.obs_dim)).astype(np.float32),
                actions=rng.uniform(-1, 1, size=(length, spec.act_dim)).astype(np.float32),
                rewards=rng.uniform(0, 1, size=length).astype(np.float32),
                terminations=np.zeros(length, dtype=bool),
                truncations=truncations,
                final_observation=rng.normal(size=spec.obs_dim).astype(np.float32),
            )
        )
    return EpisodeDataset.from_episodes(made, source="synthetic")


def _timed(fn: Any, repeats: int, warmup: int) -> dict[str, float]:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    array = np.array(times)
    return {
        "mean_ms": round(1000 * float(array.mean()), 3),
        "std_ms": round(1000 * float(array.std()), 3),
        "repeats": repeats,
    }


def method_config(preset_name: str, task: str, method: str) -> TrainConfig:
    """The preset's Doctor config, with ``method`` (DT keeps Doctor's sizes)."""
    config = preset(preset_name, task=task, method="doctor")
    return dataclasses.replace(config, method=method)


def run_compute(
    out: Path,
    *,
    task: str = "hopper-medium-replay",
    preset_name: str = "cpu",
    batch_sizes: Sequence[int] = (2048,),
    num_candidates: Sequence[int] = (300, 1),
    repeats: int = 10,
    warmup: int = 3,
    threads: int | None = None,
    device: str = "cpu",
    command: str = "",
) -> dict[str, Any]:
    from doctor_rl.agent import Agent
    from doctor_rl.train import Trainer

    if threads is not None:
        torch.set_num_threads(threads)
    data = synthetic_dataset(task)
    rows: list[dict[str, Any]] = []
    out.mkdir(parents=True, exist_ok=True)
    for method in METHODS:
        base = method_config(preset_name, task, method)
        for batch in dict.fromkeys([*batch_sizes, base.batch_size]):
            config = dataclasses.replace(
                base,
                batch_size=batch,
                runtime=dataclasses.replace(base.runtime, device=device),
            )
            trainer = Trainer(config, out, dataset=data, progress=False)  # writes nothing
            timing = _timed(trainer.train_step, repeats, warmup)
            rows.append({"method": method, "what": "train step", "batch": batch, **timing})
        model = trainer.model.eval()
        agent = Agent(out, Path("-"), config, trainer.normalization, model, {})
        obs = np.zeros((1, data.obs_dim), dtype=np.float32)
        for n in num_candidates if get_method(method).value_head else [1]:
            policy = agent.batched_policy(np.array([1.0]), DoubleCheckConfig(num_candidates=n))
            for _ in range(config.resolved_context()):  # a full window, as mid-episode
                policy.act(obs)
                policy.observe(np.zeros(1))

            def step(policy: Any = policy, obs: np.ndarray = obs) -> None:
                policy.act(obs)
                policy.observe(np.zeros(1))

            timing = _timed(step, repeats * 5, warmup)
            label = f"N = {n}" if get_method(method).value_head else "–"
            rows.append({"method": method, "what": "inference step", "candidates": label, **timing})
    reference = method_config(preset_name, task, "doctor")
    summary = {
        "task": task,
        "preset": preset_name,
        "model": dataclasses.asdict(reference.model),
        "context": reference.resolved_context(),
        "bf16_training": reference.runtime.bf16,
        "bf16_inference": DoubleCheckConfig().bf16,
        "device": device,
        "rows": rows,
        "machine": machine(),
        "command": command,
        "code_version": code_version(),
        "package_versions": package_versions(),
    }
    write_json(out / "compute.json", summary)
    write_text_atomic(out / "compute.md", format_compute(summary))
    return summary


def format_compute(summary: dict[str, Any]) -> str:
    m, model = summary["machine"], summary["model"]
    lines = [
        f"E6 compute, {summary['task']} sizes, `{summary['preset']}` preset: width "
        f"{model['width']}, {model['encoder_layers']}+{model['decoder_layers']} blocks, "
        f"context {summary['context']}, value width {model['value_width']}; training bf16 "
        f"{summary['bf16_training']}, inference bf16 {summary['bf16_inference']}; device "
        f"{summary['device']}.",
        "",
        "| method | measured | batch / N | ms (mean ± std) |",
        "|---|---|---|---|",
    ]
    for row in summary["rows"]:
        size = row.get("batch", row.get("candidates"))
        timing = f"{row['mean_ms']:.1f} ± {row['std_ms']:.1f}"
        lines.append(f"| {row['method']} | {row['what']} | {size} | {timing} |")
    lines += [
        "",
        f"Machine: {m.get('processor')}, {m.get('cpu_count')} CPUs, torch threads "
        f"{m.get('torch_threads')}" + (f", {m['gpu']}" if m.get("gpu") else "") + f"; code "
        f"{summary['code_version']}.",
        "An inference step is one environment's action: Doctor's N candidates and their q in "
        "one batch; MTM's single reconstruction pass; DT's causal pass.",
    ]
    if summary.get("command"):
        lines += ["", f"Command: `{summary['command']}`"]
    return "\n".join(lines) + "\n"
