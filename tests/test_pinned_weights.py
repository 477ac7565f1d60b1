"""What a fixed-seed run computes, pinned (issue 41): tiny runs of every method, trained
in a child process with the portable mode's numeric code paths, give the weights whose
sha256 ``tests/pinned/weights.json`` recorded before the refactors of issue 41. A change
that moves code without changing what it computes keeps them; one that changes a run's
arithmetic fails here and must say so (and re-record, with the reason in the commit).

The hashes are recorded per CPU kind: the portable mode pins torch's and MKL's kernels,
but until a second kind confirms the bytes (issue 39 item 3) a kind without a record
skips, naming the command that records it."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from tests.pinned.launch import run_probe

HERE = Path(__file__).resolve().parent
RECORD = HERE / "pinned" / "weights.json"


def cpu_kind() -> str:
    """'AuthenticAMD avx2' / 'GenuineIntel avx512': the vendor and the widest vector unit."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return "unknown"
    vendor = next((ln.split(":")[1].strip() for ln in info.splitlines() if "vendor_id" in ln), "?")
    flags = next((ln for ln in info.splitlines() if ln.startswith("flags")), "")
    widest = "avx512" if " avx512f" in flags else "avx2" if " avx2" in flags else "sse"
    return f"{vendor} {widest}"


def probe() -> dict[str, str]:
    done = run_probe(timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return dict(json.loads(done.stdout))


def test_fixed_seed_runs_train_to_the_recorded_weights() -> None:
    recorded = json.loads(RECORD.read_text())["hashes"]
    kind = cpu_kind()
    if kind not in recorded:
        pytest.skip(
            f"no weights recorded for CPU kind {kind!r} (recorded: {', '.join(recorded)}); "
            "record them with: python -m tests.test_pinned_weights --record"
        )
    assert probe() == recorded[kind]


if __name__ == "__main__" and sys.argv[1:] == ["--record"]:
    data = json.loads(RECORD.read_text()) if RECORD.is_file() else {"hashes": {}}
    data["about"] = (
        "sha256 of tiny fixed-seed runs' weights (tests/pinned/weights_probe.py, portable "
        "mode), per CPU kind; written by python -m tests.test_pinned_weights --record"
    )
    data["hashes"][cpu_kind()] = probe()
    RECORD.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
