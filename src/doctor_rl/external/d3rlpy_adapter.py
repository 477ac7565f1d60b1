"""TD baselines (IQL, CQL, TD3+BC, BC) from d3rlpy, on our data and our evaluator.

d3rlpy 2.8 pins ``gymnasium==1.0`` and needs the old ``gym``, while our stack
(Gymnasium-Robotics 1.4) needs gymnasium ≥ 1.2, so d3rlpy lives in its own virtual
environment (``doctor-rl baselines setup-d3rlpy``; default
``~/.cache/doctor-rl/d3rlpy-venv``, or the interpreter named by
``DOCTOR_RL_D3RLPY_PYTHON``). This module, in our environment:

- writes the dataset (observations z-scored with the data's statistics, as TD3+BC
  does; terminals and timeouts as recorded) to ``data.npz`` and a job JSON, and runs
  ``d3rlpy_worker.py train`` in that interpreter; the worker trains with d3rlpy's own
  algorithm and saves safetensors checkpoints;
- evaluates a checkpoint with *our* evaluator (same environments, same seeds) through
  :class:`D3rlpyAgent`, whose policy sends each step's observations to a
  ``d3rlpy_worker.py serve`` process and reads back the actions (raw float32 over a
  pipe; nothing pickled).

The algorithms are d3rlpy's, not reimplemented; hyper-parameters are d3rlpy's defaults
(IQL: its paper's locomotion settings) with batch 256.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from doctor_rl.core.checkpoint import checkpoint_name
from doctor_rl.core.files import write_json
from doctor_rl.core.provenance import code_version, package_versions
from doctor_rl.core.records import (
    SEED_MAX,
    from_record,
    read_json_object,
    require_int,
    require_real,
)
from doctor_rl.core.run_folder import check_run_task, dataset_record, read_dataset_record
from doctor_rl.core.runtime_config import THREADS_MAX
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.normalization import Normalization
from doctor_rl.tasks import Task, get_task


@dataclass(frozen=True)
class ExternalMethod:
    """One of d3rlpy's algorithms, as the registry knows it: its name (the worker's
    ``ALGORITHMS`` builds its d3rlpy config) and whether it scales rewards by 1000 /
    (max − min episode return) on locomotion, as IQL's paper does."""

    name: str
    library: str = "d3rlpy"
    locomotion_reward_scaling: bool = False


D3RLPY: dict[str, ExternalMethod] = {
    m.name: m
    for m in (
        ExternalMethod("iql", locomotion_reward_scaling=True),
        ExternalMethod("cql"),
        ExternalMethod("td3bc"),
        ExternalMethod("bc"),
    )
}
D3RLPY_VERSION = "2.8.1"
WORKER = Path(__file__).with_name("d3rlpy_worker.py")
DEFAULT_VENV = Path("~/.cache/doctor-rl/d3rlpy-venv").expanduser()


def d3rlpy_python() -> Path:
    """The interpreter of d3rlpy's environment (``DOCTOR_RL_D3RLPY_PYTHON`` or the default
    venv); a clear error if it is missing."""
    named = os.environ.get("DOCTOR_RL_D3RLPY_PYTHON")
    python = Path(named) if named else DEFAULT_VENV / "bin" / "python"
    if not python.exists():
        raise FileNotFoundError(
            f"no d3rlpy environment at {python}: run `doctor-rl baselines setup-d3rlpy` "
            "(or point DOCTOR_RL_D3RLPY_PYTHON at a Python with d3rlpy 2.8 and safetensors)"
        )
    return python


def setup_venv(path: Path = DEFAULT_VENV, quiet: bool = True) -> Path:
    """Create d3rlpy's virtual environment (torch pinned as ours, d3rlpy, safetensors)."""
    python = path / "bin" / "python"
    if not python.exists():
        subprocess.run([sys.executable, "-m", "venv", str(path)], check=True)
    pip = [str(python), "-m", "pip", "install", *(["--quiet"] if quiet else [])]
    import torch

    subprocess.run([*pip, f"torch=={torch.__version__.split('+')[0]}"], check=True)
    subprocess.run([*pip, f"d3rlpy=={D3RLPY_VERSION}", "safetensors"], check=True)
    return python


@dataclass
class BaselineConfig:
    task: str
    method: str  # iql, cql, td3bc, bc
    seed: int = 0
    steps: int = 5000  # gradient steps (the benchmark gives the preset's)
    checkpoint_every: int = 1000
    batch_size: int = 256  # d3rlpy's usual batch
    discount: float = 0.99  # d3rlpy's γ (recorded; evaluation does not use it)
    dataset: str | None = None
    threads: int | None = None
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.method not in D3RLPY:
            raise ValueError(f"method must be one of {', '.join(D3RLPY)}, got {self.method!r}")
        require_int("seed", self.seed, 0, SEED_MAX)
        for name in ("steps", "checkpoint_every", "batch_size"):
            require_int(name, getattr(self, name))
        require_real("discount", self.discount, 0.0, 1.0, low_open=True)
        if self.threads is not None:
            require_int("threads", self.threads, 1, THREADS_MAX)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def reward_scale(config: BaselineConfig, dataset: EpisodeDataset) -> float:
    """IQL's locomotion reward scaling, 1000 / (max − min episode return); 1 otherwise."""
    method = D3RLPY[config.method]
    if not method.locomotion_reward_scaling or get_task(config.task).family != "locomotion":
        return 1.0
    returns = dataset.episode_returns()
    return float(1000.0 / max(returns.max() - returns.min(), 1e-6))


def _job(config: BaselineConfig, run_dir: Path, dataset: EpisodeDataset) -> dict[str, Any]:
    return {
        "algorithm": config.method,
        "batch_size": config.batch_size,
        "steps": config.steps,
        "checkpoint_every": config.checkpoint_every,
        "seed": config.seed,
        "data": str(run_dir / "data.npz"),
        "out": str(run_dir),
        "obs_dim": dataset.obs_dim,
        "act_dim": dataset.act_dim,
        "reward_scale": reward_scale(config, dataset),
        "threads": config.threads,
        "device": config.device,
    }


def final_checkpoint(config: BaselineConfig, run_dir: Path) -> Path:
    """Where the last checkpoint of a finished run is."""
    return run_dir / "checkpoints" / f"{checkpoint_name(config.steps)}.safetensors"


def checkpoints(run_dir: Path) -> list[Path]:
    return sorted((run_dir / "checkpoints").glob("step_*.safetensors"))


def train_d3rlpy(config: BaselineConfig, run_dir: Path, dataset: EpisodeDataset) -> Path:
    """Train one d3rlpy baseline into ``run_dir``; returns the last checkpoint. A run
    whose last checkpoint exists is not retrained; an unfinished one starts over
    (d3rlpy's training loop cannot resume)."""
    if config.method not in D3RLPY:
        raise ValueError(f"unknown d3rlpy method {config.method!r} ({', '.join(D3RLPY)})")
    final = final_checkpoint(config, run_dir)
    if final.exists():
        return final
    python = d3rlpy_python()
    shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    norm = Normalization.from_dataset(dataset, 1.0, 1e-3)
    mean, std = np.array(norm.state_mean, np.float32), np.array(norm.state_std, np.float32)
    ends = dataset.episode_starts[1:] - 1
    timeouts = dataset.truncations.copy()
    timeouts[ends] |= ~dataset.terminations[ends]  # every episode ends in one or the other
    np.savez(
        run_dir / "data.npz",
        observations=((dataset.observations - mean) / std).astype(np.float32),
        actions=dataset.actions,
        rewards=dataset.rewards,
        terminals=dataset.terminations,
        timeouts=timeouts,
    )
    job = _job(config, run_dir, dataset)
    write_json(run_dir / "job.json", job)
    write_json(run_dir / "config.json", {"kind": "d3rlpy", **config.to_dict()})
    write_json(run_dir / "normalization.json", norm.to_dict())
    write_json(
        run_dir / "dataset.json",
        {
            **dataset_record(dataset, config.dataset or config.task),
            "code_version": code_version(),
            "package_versions": package_versions(),
            "d3rlpy": D3RLPY_VERSION,
        },
    )
    with (run_dir / "worker.log").open("w") as log:
        done = subprocess.run(
            [str(python), str(WORKER), "train", str(run_dir / "job.json")],
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    (run_dir / "data.npz").unlink(missing_ok=True)  # a copy of the dataset: not kept
    if done.returncode != 0 or not final.exists():
        tail = (run_dir / "worker.log").read_text()[-2000:]
        raise RuntimeError(f"d3rlpy {config.method} training failed in {run_dir}:\n{tail}")
    return final


class D3rlpyPolicy:
    """Deterministic actions from a ``d3rlpy_worker.py serve`` process, for E
    environments in lockstep (the target return is ignored: these are not
    return-conditioned)."""

    def __init__(self, job: Path, weights: Path, normalization: Normalization):
        self.mean = np.array(normalization.state_mean, dtype=np.float32)
        self.std = np.array(normalization.state_std, dtype=np.float32)
        self.act_dim = int(json.loads(job.read_text())["act_dim"])
        self.process = subprocess.Popen(
            [str(d3rlpy_python()), str(WORKER), "serve", str(job), str(weights)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
        )
        self._stdin: IO[bytes] = self.process.stdin  # type: ignore[assignment]
        self._stdout: IO[bytes] = self.process.stdout  # type: ignore[assignment]
        while True:  # d3rlpy may print notices before the server is up
            line = self._stdout.readline()
            if not line:
                raise RuntimeError(f"the d3rlpy policy server for {weights} did not start")
            if line == b"ready\n":
                break

    def act(self, observations: np.ndarray) -> np.ndarray:
        rows = np.asarray(observations, dtype=np.float32).reshape(len(observations), -1)
        normed = ((rows - self.mean) / self.std).astype("<f4")
        self._stdin.write(struct.pack("<I", len(normed)) + normed.tobytes())
        self._stdin.flush()
        size = 4 * len(normed) * self.act_dim
        raw = self._stdout.read(size)
        if len(raw) != size:
            raise RuntimeError("the d3rlpy policy server stopped mid-request")
        return np.frombuffer(raw, dtype="<f4").reshape(len(normed), self.act_dim).copy()

    def observe(self, rewards: np.ndarray) -> None:
        pass

    def close(self, timeout: float = 30.0) -> None:
        """Ask the server to stop. Every answer is in by now, so a server that has not
        exited after ``timeout`` seconds (a slow exit, or a sweep that was paused while
        it waited) is killed instead of failing the evaluation."""
        if self.process.poll() is not None:
            return
        try:
            self._stdin.write(struct.pack("<I", 0))
            self._stdin.flush()
            self.process.wait(timeout=timeout)
        except (subprocess.TimeoutExpired, BrokenPipeError):
            self.process.kill()
            self.process.wait()


class D3rlpyAgent:
    """A trained d3rlpy baseline as our evaluator sees an agent."""

    def __init__(self, run_dir: Path, checkpoint: Path):
        self.run_dir, self.checkpoint = run_dir, checkpoint
        path = run_dir / "config.json"
        saved = read_json_object(path)
        saved.pop("kind", None)
        self.config = from_record(BaselineConfig, saved, str(path))
        task = get_task(self.config.task)
        self.dataset_record: dict[str, Any] = read_dataset_record(run_dir)
        check_run_task(run_dir, self.config.task, self.config.dataset, self.dataset_record)
        self.normalization = Normalization.load(run_dir / "normalization.json", task.obs_dim)

    @classmethod
    def load(cls, path: Path) -> D3rlpyAgent:
        """``path``: a run folder (its last checkpoint) or one checkpoint file."""
        if path.is_file():
            return cls(path.parent.parent, path)
        found = checkpoints(path)
        if not found:
            raise FileNotFoundError(f"{path} holds no d3rlpy checkpoint")
        return cls(path, found[-1])

    @property
    def task(self) -> Task:
        return get_task(self.config.task)

    def batched_policy(
        self, target_returns: np.ndarray, double_check: Any = None, seed: int = 0
    ) -> D3rlpyPolicy:
        return D3rlpyPolicy(self.run_dir / "job.json", self.checkpoint, self.normalization)
