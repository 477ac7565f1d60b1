"""Run a Python child on an emulated x86-64 CPU (QEMU user mode), for checking that the
portable build mode's bytes do not depend on the CPU kind when no machine of another
kind is at hand.

``qemu-x86_64 -cpu MODEL`` runs the same binaries with the CPUID of MODEL (vendor string,
feature flags), so NumPy, torch, oneDNN, MKL and glibc take the branches they would take
on such a CPU; QEMU's software floating point rounds every SSE / AVX / FMA instruction as
IEEE 754 prescribes, so an emulated run computes what a real CPU of that kind running
the same instructions computes. Two limits: QEMU 7.2's emulator has no AVX-512 (an
emulated Xeon model drops those flags, so the Intel Xeon hosts' AVX-512 and AMX kernels
are not exercised), and a child process the emulated program starts runs natively
(QEMU user mode does not follow ``exec``), so the numeric work must be in the emulated
process itself. Debian / Ubuntu: ``apt-get install qemu-user``.
"""

from __future__ import annotations

import functools
import json
import shutil
import subprocess
import sys

QEMU = "qemu-x86_64"

# What the libraries see of the CPU, printed by a child under the emulator (unpinned:
# NPY_DISABLE_CPU_FEATURES would hide NumPy's view of it).
_SEEN = """
import json, torch
from numpy._core._multiarray_umath import __cpu_features__ as f
print(json.dumps({
    "numpy_features": sorted(k for k in ("SSE42", "AVX", "F16C", "FMA3", "AVX2", "AVX512F",
        "AVX512_SKX") if f.get(k)),
    "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
}))
"""


@functools.cache
def qemu_models() -> tuple[str, ...]:
    """The CPU models the installed emulator offers (``qemu-x86_64 -cpu help``)."""
    if shutil.which(QEMU) is None:
        raise SystemExit(
            f"--emulate-cpu: {QEMU} is not on PATH (Debian / Ubuntu: apt-get install qemu-user)"
        )
    # (it lists them and exits 1)
    listing = subprocess.run([QEMU, "-cpu", "help"], capture_output=True, text=True, check=False)
    return tuple(line.split()[1] for line in listing.stdout.splitlines() if line.startswith("x86 "))


def qemu_prefix(model: str) -> list[str]:
    """The command prefix that runs a program on the emulated ``model``; refuses a model
    the emulator does not offer, naming a few it does."""
    models = qemu_models()
    if model not in models:
        examples = ", ".join(
            m for m in ("Haswell-noTSX", "SandyBridge", "EPYC-Rome") if m in models
        )
        raise SystemExit(
            f"--emulate-cpu: {QEMU} has no CPU model {model!r} (e.g. {examples}; "
            f"all {len(models)}: {QEMU} -cpu help)"
        )
    return [QEMU, "-cpu", model]


def qemu_version() -> str:
    done = subprocess.run([QEMU, "--version"], capture_output=True, text=True, check=True)
    return done.stdout.splitlines()[0].strip()


def failure(done: subprocess.CompletedProcess[str]) -> str:
    """A failed child's exit status and last stderr lines, without QEMU's notes on CPUID
    features its emulator lacks (one per feature, at every start)."""
    tail = [ln for ln in done.stderr.splitlines() if "TCG doesn't support" not in ln]
    return f"exit {done.returncode}: {' '.join(tail[-2:])}"


def cpu_seen(model: str | None) -> dict[str, object]:
    """What NumPy and torch detect on the emulated ``model`` (None: on this host)."""
    prefix = [] if model is None else qemu_prefix(model)
    done = subprocess.run(
        [*prefix, sys.executable, "-c", _SEEN], capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        return {"error": failure(done)}
    seen: dict[str, object] = json.loads(done.stdout.strip().splitlines()[-1])
    return seen
