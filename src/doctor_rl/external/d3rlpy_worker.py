"""The d3rlpy side of the TD baselines: runs *inside d3rlpy's own virtual environment*.

d3rlpy 2.8 pins gymnasium 1.0 (and needs the old ``gym``); doctor-rl's stack needs
gymnasium ≥ 1.2, so the two cannot share one environment. This file imports only
numpy, torch, safetensors and d3rlpy (never doctor_rl) and is run as a script by
``doctor_rl.external.d3rlpy_adapter``:

- ``python d3rlpy_worker.py train JOB.json``: trains the algorithm named in the job on
  ``data.npz`` (observations already normalised by the caller, ``allow_pickle`` off)
  and writes ``checkpoints/step_XXXXXXXX.safetensors`` (every torch module of the
  algorithm, by name) every ``checkpoint_every`` steps, each under a temporary name
  then renamed. Prints one JSON line per checkpoint.
- ``python d3rlpy_worker.py serve JOB.json WEIGHTS``: rebuilds the algorithm, loads the
  weights and answers action requests on stdin/stdout: a request is a little-endian
  uint32 row count then that many float32 observation rows; the reply is the
  deterministic actions as float32 rows. A zero row count ends the server.

Nothing is pickled: d3rlpy's own ``save_model`` (``torch.save``) is not used.
"""

from __future__ import annotations

import json
import os
import struct
import sys
from pathlib import Path
from typing import Any

import numpy as np


def _iql(d3rlpy: Any, batch: int, scaler: Any) -> Any:
    """IQL paper's locomotion settings, as d3rlpy's reproduction uses them."""
    return d3rlpy.algos.IQLConfig(
        batch_size=batch,
        actor_learning_rate=3e-4,
        critic_learning_rate=3e-4,
        expectile=0.7,
        weight_temp=3.0,
        max_weight=100.0,
        reward_scaler=scaler,
    )


# Each registered d3rlpy method (doctor_rl.external.d3rlpy_adapter.D3RLPY) by name: its
# d3rlpy config from (d3rlpy, batch size, reward scaler).
ALGORITHMS: dict[str, Any] = {
    "iql": _iql,
    "cql": lambda d3rlpy, batch, scaler: d3rlpy.algos.CQLConfig(
        batch_size=batch, reward_scaler=scaler
    ),
    "td3bc": lambda d3rlpy, batch, scaler: d3rlpy.algos.TD3PlusBCConfig(
        batch_size=batch, reward_scaler=scaler
    ),
    "bc": lambda d3rlpy, batch, scaler: d3rlpy.algos.BCConfig(batch_size=batch),
}


def make_algorithm(job: dict[str, Any]) -> Any:
    import d3rlpy

    name, batch = job["algorithm"], int(job["batch_size"])
    scaler = d3rlpy.preprocessing.MultiplyRewardScaler(float(job.get("reward_scale", 1.0)))
    if name not in ALGORITHMS:
        raise SystemExit(f"unknown algorithm {name!r} ({', '.join(ALGORITHMS)})")
    config = ALGORITHMS[name](d3rlpy, batch, scaler)
    return config.create(device=job.get("device", "cpu"))


def module_tensors(algo: Any) -> dict[str, Any]:
    modules = algo.impl.modules.get_torch_modules()
    return {
        f"{name}.{key}": value.detach().cpu().contiguous()
        for name, module in modules.items()
        for key, value in module.state_dict().items()
    }


def load_module_tensors(algo: Any, tensors: dict[str, Any]) -> None:
    for name, module in algo.impl.modules.get_torch_modules().items():
        prefix = name + "."
        module.load_state_dict(
            {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
        )


def train(job_path: Path) -> None:
    import d3rlpy
    import torch
    from safetensors.torch import save_file

    job = json.loads(job_path.read_text())
    if job.get("threads"):
        torch.set_num_threads(int(job["threads"]))
    d3rlpy.seed(int(job["seed"]))
    data = np.load(job["data"], allow_pickle=False)
    dataset = d3rlpy.dataset.MDPDataset(
        observations=data["observations"],
        actions=data["actions"],
        rewards=data["rewards"],
        terminals=data["terminals"],
        timeouts=data["timeouts"],
        action_space=d3rlpy.constants.ActionSpace.CONTINUOUS,
    )
    algo = make_algorithm(job)
    folder = Path(job["out"]) / "checkpoints"
    folder.mkdir(parents=True, exist_ok=True)

    def save(algo: Any, epoch: int, total_step: int) -> None:
        path = folder / f"step_{total_step:08d}.safetensors"  # checkpoint.checkpoint_name
        tmp = path.with_name(f".{path.name}.tmp")
        save_file(module_tensors(algo), str(tmp))
        os.replace(tmp, path)
        print(json.dumps({"step": total_step, "checkpoint": str(path)}), flush=True)

    algo.fit(
        dataset,
        n_steps=int(job["steps"]),
        n_steps_per_epoch=int(job["checkpoint_every"]),
        experiment_name="doctor-rl",
        with_timestamp=False,
        logger_adapter=d3rlpy.logging.NoopAdapterFactory(),
        show_progress=False,
        epoch_callback=save,
    )


def serve(job_path: Path, weights: Path) -> None:
    from safetensors.torch import load_file

    job = json.loads(job_path.read_text())
    algo = make_algorithm(job)
    obs_dim, act_dim = int(job["obs_dim"]), int(job["act_dim"])
    algo.create_impl((obs_dim,), act_dim)
    load_module_tensors(algo, load_file(str(weights)))
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    stdout.write(b"ready\n")
    stdout.flush()
    while True:
        header = stdin.read(4)
        if len(header) < 4:
            return
        (rows,) = struct.unpack("<I", header)
        if rows == 0:
            return
        raw = stdin.read(4 * rows * obs_dim)
        observations = np.frombuffer(raw, dtype="<f4").reshape(rows, obs_dim)
        actions = np.asarray(algo.predict(observations), dtype="<f4").reshape(rows, act_dim)
        stdout.write(actions.tobytes())
        stdout.flush()


if __name__ == "__main__":
    command = sys.argv[1] if len(sys.argv) > 1 else ""
    if command == "train" and len(sys.argv) == 3:
        train(Path(sys.argv[2]))
    elif command == "serve" and len(sys.argv) == 4:
        serve(Path(sys.argv[2]), Path(sys.argv[3]))
    else:
        raise SystemExit("usage: d3rlpy_worker.py train JOB.json | serve JOB.json WEIGHTS")
