"""The portable build mode: a dataset build whose bytes do not depend on the host's CPU.

Float results of the same NumPy / torch code differ between x86-64 CPUs because the
libraries pick their kernels by what the CPU offers (AVX2, AVX-512, AMX): an SB3 agent
trained on an AMD EPYC and on an Intel Xeon already differs after one chunk
(docs/datasets.md). Every such choice can be pinned, but only before the libraries are
loaded, so a portable build runs in a child process whose environment pins them:

- torch's CPU kernels at the level every x86-64 CPU has (``ATEN_CPU_CAPABILITY=default``);
- oneDNN at SSE4.1 (``ONEDNN_MAX_CPU_ISA``);
- MKL's conditional numerical reproducibility branch, strict (``MKL_CBWR=COMPATIBLE,STRICT``);
- NumPy's run-time SIMD dispatch off (``NPY_DISABLE_CPU_FEATURES``: every dispatched
  target of the installed NumPy), so it runs its baseline kernels;
- one thread for OpenMP, MKL and torch (a reduction's order depends on the split).

:func:`build_in_child` starts the child; inside it, :func:`current_mode` reads back what
the libraries actually run with and the build records it in the dataset's metadata
(``build_mode``). ``data build --native`` builds in this process with the CPU's own
fastest paths (bytes then hold only on this kind of CPU).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Any, Literal

BuildMode = Literal["portable", "native"]
BUILD_MODES: tuple[BuildMode, ...] = ("portable", "native")
MARKER = "DOCTOR_RL_PORTABLE_BUILD"  # set in the child: "this process is pinned"


def _numpy_dispatch_targets() -> str:
    """Every SIMD target the installed NumPy may dispatch to at run time (disabled in the
    child; a target this CPU lacks is simply not used). The parent's NumPy is the
    child's, so the list read here is the right one there."""
    from numpy._core import _multiarray_umath  # type: ignore[attr-defined]

    return " ".join(_multiarray_umath.__cpu_dispatch__)


def portable_environment() -> dict[str, str]:
    """The environment variables that pin the numeric code paths (see the module doc)."""
    return {
        "ATEN_CPU_CAPABILITY": "default",
        "ONEDNN_MAX_CPU_ISA": "SSE41",
        "MKL_CBWR": "COMPATIBLE,STRICT",
        "NPY_DISABLE_CPU_FEATURES": _numpy_dispatch_targets(),
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
        MARKER: "1",
    }


def in_portable_process() -> bool:
    """Whether this process was started pinned (the libraries read the settings at load)."""
    return os.environ.get(MARKER) == "1"


def current_mode() -> dict[str, Any]:
    """The mode this process builds in, with what the libraries report they run: recorded
    in a build's metadata and a behaviour folder. In a portable process it also sets
    torch to one thread (``OMP_NUM_THREADS=1`` already makes that torch's default; this
    holds it should anything in the child have changed it). Refuses a process that
    carries the marker but not every pinned setting (a hand-made environment)."""
    import numpy as np
    import torch

    if not in_portable_process():
        return {"mode": "native"}
    wanted = portable_environment()
    wrong = [k for k, v in wanted.items() if os.environ.get(k) != v]
    if wrong:
        raise RuntimeError(
            f"{MARKER}=1 is set but {', '.join(wrong)} are not the portable mode's settings; "
            "start portable builds through `doctor-rl data build` (it sets them)"
        )
    torch.set_num_threads(1)
    from numpy._core import _multiarray_umath  # type: ignore[attr-defined]

    features = _multiarray_umath.__cpu_features__
    dispatched = set(wanted["NPY_DISABLE_CPU_FEATURES"].split())
    return {
        "mode": "portable",
        "settings": {k: v for k, v in wanted.items() if k != MARKER},
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": torch.get_num_threads(),
        "numpy_dispatch_on": sorted(f for f in dispatched if features.get(f)),
        "numpy": np.__version__,
    }


def mode_name(record: dict[str, Any] | None) -> BuildMode:
    """The mode a recorded ``build_mode`` names; a record from before the modes is native."""
    name = (record or {}).get("mode", "native")
    if name not in BUILD_MODES:
        raise ValueError(f"build_mode.mode must be one of {', '.join(BUILD_MODES)}, got {name!r}")
    return name  # type: ignore[no-any-return]


def build_in_child(arguments: dict[str, Any]) -> None:
    """Run :func:`doctor_rl.data.build.build_dataset` with ``arguments`` (JSON-able
    keywords) in a pinned child process; its progress goes to this process's stderr.
    When it fails, raises the child's error again here, as the same type where it is
    one of ``_RAISED`` (else ``RuntimeError``), with the child's message."""
    env = {**os.environ, **portable_environment()}
    done = subprocess.run(
        [sys.executable, "-m", "doctor_rl.data.portable", json.dumps(arguments)],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
        check=False,
    )
    if done.returncode == 0:
        return
    try:
        failure = json.loads(done.stdout.strip().splitlines()[-1])
        kind, message = _RAISED[failure["type"]], str(failure["message"])
    except (IndexError, KeyError, TypeError, ValueError):
        kind, message = RuntimeError, f"the portable build process exited with {done.returncode}"
    raise kind(message)


# The errors a build raises for a user to read, re-raised as themselves in the parent
# (the CLI turns them into one line); anything else arrives as a RuntimeError.
_RAISED: dict[str, type[Exception]] = {
    cls.__name__: cls
    for cls in (
        ValueError,
        FileExistsError,
        FileNotFoundError,
        NotImplementedError,
        ImportError,
        RuntimeError,
        OSError,
    )
}


def _child_main(argument: str) -> int:
    from doctor_rl.data.build import build_dataset

    try:
        build_dataset(
            **json.loads(argument), mode="portable", log=lambda line: print(line, file=sys.stderr)
        )
    except Exception as exc:  # reported to the parent as one JSON line on stdout
        kind = type(exc).__name__ if type(exc).__name__ in _RAISED else "RuntimeError"
        print(json.dumps({"type": kind, "message": str(exc)}))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv[1]))
