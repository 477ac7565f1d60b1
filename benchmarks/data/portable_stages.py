"""Which stage of a locomotion build gives other bytes on another CPU kind: each stage of
the behaviour agent's training, alone, hashed in the portable mode on this host and on
emulated CPUs (QEMU user mode, ``benchmarks/data/emulation.py``).

    python -m benchmarks.data.portable_stages --cpus EPYC-Rome,Haswell-noTSX

Stages (each from a fixed seed, each a sha256 of what it computes):
- ``physics``: Hopper-v5 stepped with fixed uniform actions (MuJoCo, Gymnasium, NumPy);
- ``numpy_blas``: NumPy matrix products (NumPy's bundled OpenBLAS);
- ``torch_ops``: single torch ops on fixed tensors, one hash each (``OPS``);
- ``torch_mlp``: a 64×64 tanh MLP trained with Adam on fixed data (torch, MKL);
- ``ppo``: SB3 PPO on Hopper-v5 for one rollout of 2048 steps and its update (all of it).

Writes docs/results/datasets/portable_stages_emulated_cpus.json (or ``--out``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

STAGES = ("physics", "numpy_blas", "torch_ops", "torch_mlp", "ppo")
# torch_ops' parts, each hashed on its own (where a stage differs, which op)
OPS = (
    "matmul",
    "tanh",
    "exp",
    "log",
    "sqrt",
    "sqrt_f64",
    "rsqrt",
    "numpy_sqrt",
    "div",
    "sum",
    "norm",
    "softmax",
    "adam",
)


def _digest(*arrays: Any) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def physics() -> str:
    import gymnasium as gym

    env = gym.make("Hopper-v5")
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    seen = [obs]
    for _ in range(3000):
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 3))
        seen.append(np.append(obs, reward))
        if terminated or truncated:
            obs, _ = env.reset()
    return _digest(*seen)


def numpy_blas() -> str:
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((256, 300)), rng.standard_normal((300, 200))
    return _digest(a @ b, a.astype(np.float32) @ b.astype(np.float32))


def torch_ops() -> dict[str, str]:
    import torch

    g = torch.Generator().manual_seed(0)
    x, w = torch.randn(512, 64, generator=g), torch.randn(64, 64, generator=g)
    pos = x.abs() + 0.1
    p = torch.nn.Parameter(w.clone())
    opt = torch.optim.Adam([p], lr=3e-4)
    for _ in range(3):
        opt.zero_grad()
        (p * x[:64]).sum().backward()
        opt.step()
    results = {
        "matmul": x @ w,
        "tanh": torch.tanh(x),
        "exp": torch.exp(x),
        "log": torch.log(pos),
        "sqrt": torch.sqrt(pos),
        "sqrt_f64": torch.sqrt(pos.double()),
        "rsqrt": torch.rsqrt(pos),
        "numpy_sqrt": torch.from_numpy(np.sqrt(pos.numpy())),
        "div": x / pos,
        "sum": x.sum(0),
        "norm": torch.linalg.vector_norm(x, dim=1),
        "softmax": torch.softmax(x, dim=1),
        "adam": p.detach(),
    }
    return {name: _digest(results[name].numpy()) for name in OPS}


def torch_mlp() -> str:
    import torch

    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(11, 64), torch.nn.Tanh(), torch.nn.Linear(64, 64), torch.nn.Tanh()
    )
    net.append(torch.nn.Linear(64, 3))
    opt = torch.optim.Adam(net.parameters(), lr=3e-4)
    x, y = torch.randn(512, 11), torch.randn(512, 3)
    for _ in range(50):
        loss = torch.distributions.Normal(net(x), torch.ones(3)).log_prob(y).mean().neg()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 0.5)
        opt.step()
    return _digest(*(p.detach().numpy() for p in net.parameters()))


def ppo() -> str:
    import gymnasium as gym
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", gym.make("Hopper-v5"), n_steps=2048, batch_size=64, seed=0)
    model.learn(2048)
    return _digest(*(p.detach().numpy() for p in model.policy.parameters()))


def _child() -> None:
    """Run every stage here (the emulated process) and print their hashes and times."""
    out = {}
    for name in STAGES:
        started = time.perf_counter()
        found = globals()[name]()
        out[name] = {"wall_s": round(time.perf_counter() - started, 1)}
        out[name]["ops" if isinstance(found, dict) else "sha256"] = found
    print(json.dumps(out))


def _run(model: str | None) -> dict[str, Any]:
    from benchmarks.data.emulation import failure, qemu_prefix
    from doctor_rl.data.portable import portable_environment

    prefix = [] if model is None else qemu_prefix(model)
    done = subprocess.run(
        [*prefix, sys.executable, "-m", "benchmarks.data.portable_stages", "--child"],
        env={**os.environ, **portable_environment()},
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        return {"error": failure(done)}
    found: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return found


def _same(got: dict[str, Any], host: dict[str, Any]) -> Any:
    """Whether a stage gave the host's bytes (torch_ops: per op)."""
    if "ops" in got:
        return {op: got["ops"][op] == host["ops"][op] for op in OPS}
    return got["sha256"] == host["sha256"]


def main() -> None:
    from benchmarks.data.emulation import cpu_seen, qemu_prefix, qemu_version
    from benchmarks.paths import DATASETS, command_line
    from doctor_rl.core.files import write_json
    from doctor_rl.core.provenance import code_version, host_cpu, package_versions

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cpus", default="EPYC-Rome,Haswell-noTSX")
    parser.add_argument("--out", type=Path, default=DATASETS / "portable_stages_emulated_cpus.json")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return _child()
    models = [m for m in args.cpus.split(",") if m]
    for model in models:
        qemu_prefix(model)
    host = _run(None)
    print("host", json.dumps(host), flush=True)
    rows = []
    for model in models:
        got = _run(model)
        same = {s: _same(got[s], host[s]) for s in STAGES if s in got}
        print(model, same or got, flush=True)
        rows.append({"model": model, "seen": cpu_seen(model), "stages": got, "equals_host": same})
    write_json(
        args.out,
        {
            "command": command_line(),
            "host_cpu": host_cpu(),
            "qemu": qemu_version(),
            "code_version": code_version(),
            "package_versions": package_versions(),
            "build_mode": "portable (doctor_rl.data.portable.portable_environment)",
            "host": host,
            "emulated": rows,
        },
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
