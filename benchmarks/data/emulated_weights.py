"""Train tests/pinned/weights_probe.py's tiny fixed-seed runs (every method) on emulated
CPUs of other kinds, pinned (the portable mode) and unpinned, and compare their weights'
sha256 with this host's and with tests/pinned/weights.json.

    python -m benchmarks.data.emulated_weights --cpus EPYC-Rome,Haswell-noTSX,SandyBridge

A pinned run that matches on every model says the portable mode's torch / MKL / NumPy
paths compute the same bytes on those CPU kinds; the unpinned runs are the control (they
must differ somewhere, or the probe does not reach the code paths the pins choose).
Each emulated run takes 2–4 min (QEMU user mode, ``benchmarks/data/emulation.py``).
Writes docs/results/datasets/pinned_weights_emulated_cpus.json (or ``--out``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from tests.pinned.launch import run_probe

from benchmarks.data.emulation import cpu_seen, failure, qemu_prefix, qemu_version
from benchmarks.paths import DATASETS, ROOT, command_line
from doctor_rl.core.files import write_json
from doctor_rl.core.provenance import code_version, host_cpu

RECORD = ROOT / "tests" / "pinned" / "weights.json"


def probe(model: str | None, pinned: bool) -> dict[str, Any]:
    """The probe's hashes on ``model`` (None: this host), with or without the pins (one
    thread either way: the thread count is not what is compared)."""
    started = time.perf_counter()
    done = run_probe(prefix=[] if model is None else qemu_prefix(model), pinned=pinned)
    wall = round(time.perf_counter() - started, 1)
    if done.returncode != 0:
        return {"error": failure(done), "wall_s": wall}
    return {"hashes": json.loads(done.stdout), "wall_s": wall}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cpus", default="EPYC-Rome,Haswell-noTSX,SandyBridge")
    parser.add_argument("--out", type=Path, default=DATASETS / "pinned_weights_emulated_cpus.json")
    args = parser.parse_args()
    models = [m for m in args.cpus.split(",") if m]
    for model in models:
        qemu_prefix(model)  # refuse an unknown model before any run
    recorded = json.loads(RECORD.read_text())["hashes"]
    host = {"pinned": probe(None, True), "unpinned": probe(None, False)}
    rows = []
    for model in models:
        row: dict[str, Any] = {"model": model, "seen": cpu_seen(model)}
        for pinned in (True, False):
            got = probe(model, pinned)
            key = "pinned" if pinned else "unpinned"
            mine = host[key].get("hashes")
            got["equals_host"] = None if "hashes" not in got else got["hashes"] == mine
            row[key] = got
            print(model, key, got.get("equals_host", got.get("error")), flush=True)
        rows.append(row)
    pinned_host = host["pinned"].get("hashes")
    write_json(
        args.out,
        {
            "command": command_line(),
            "host_cpu": host_cpu(),
            "host_seen": cpu_seen(None),
            "qemu": qemu_version(),
            "code_version": code_version(),
            "probe": "tests/pinned/weights_probe.py (6 steps of every method, tiny preset)",
            "host": host,
            "host_pinned_equals_record": {
                kind: pinned_host == hashes for kind, hashes in recorded.items()
            },
            "emulated": rows,
        },
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
