"""Train tiny fixed-seed runs of every method and print their weights' sha256 (JSON).

Run by ``tests/test_pinned_weights.py`` in a child process with the portable mode's
environment (``doctor_rl.data.portable``), so the numeric code paths are pinned before
torch loads. A refactor that keeps what a run computes keeps these hashes."""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
from pathlib import Path

from safetensors.torch import load_file

from doctor_rl.data.maze2d import build_maze2d
from doctor_rl.methods import METHODS, preset
from doctor_rl.train import Trainer

STEPS = 6


def weights_hash(path: Path) -> str:
    tensors = load_file(str(path))
    digest = hashlib.sha256()
    for name in sorted(tensors):
        digest.update(name.encode())
        digest.update(tensors[name].contiguous().numpy().tobytes())
    return digest.hexdigest()


def main() -> None:
    data = build_maze2d("maze2d-umaze", steps=3000, seed=0, progress=False)
    hashes = {}
    with tempfile.TemporaryDirectory() as tmp:
        # every method at its defaults, and Doctor with each other value design
        runs = [(m, {}) for m in sorted(METHODS)]
        runs += [(f"doctor:{d}", {"value_design": d}) for d in ("paper", "iql")]
        for name, extra in runs:
            method = name.split(":")[0]
            config = preset(
                "tiny", method=method, steps=STEPS, batch_size=8, seed=3, threads=1, **extra
            )
            run = Path(tmp) / name.replace(":", "_")
            Trainer(config, run, dataset=data, progress=False).train()
            step = run / "checkpoints" / f"step_{STEPS:08d}" / "weights.safetensors"
            hashes[name] = weights_hash(step)
    json.dump(hashes, sys.stdout, indent=1, sort_keys=True)


if __name__ == "__main__":
    main()
