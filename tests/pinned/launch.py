"""Start ``weights_probe.py`` in a child process: the one way both its users
(``tests/test_pinned_weights.py`` and ``benchmarks/data/emulated_weights.py``) run it.

The child gets this checkout's ``src`` on its path and one thread for OpenMP / MKL;
``pinned`` adds the portable mode's settings (``doctor_rl.data.portable``), which the
libraries read when they load — hence a child. ``prefix`` goes before the interpreter
(an emulator, e.g. ``qemu-x86_64 -cpu Haswell-noTSX``)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from doctor_rl.data.portable import portable_environment

HERE = Path(__file__).resolve().parent
SRC = HERE.parent.parent / "src"


def run_probe(
    prefix: Sequence[str] = (), pinned: bool = True, timeout: float | None = None
) -> subprocess.CompletedProcess[str]:
    """The probe's finished process (stdout: the hashes as JSON, when it exits 0)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    if pinned:
        env.update(portable_environment())
    env["PYTHONPATH"] = os.pathsep.join([str(SRC), env.get("PYTHONPATH", "")])
    return subprocess.run(
        [*prefix, sys.executable, str(HERE / "weights_probe.py")],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
