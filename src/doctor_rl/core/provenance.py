"""What produced a result: code version and package versions, recorded in every output."""

from __future__ import annotations

import functools
import subprocess
from importlib import metadata
from pathlib import Path

from doctor_rl._version import __version__

_TRACKED_PACKAGES = (
    "numpy",
    "torch",
    "gymnasium",
    "gymnasium-robotics",
    "mujoco",
    "minari",
    "h5py",
    "stable-baselines3",
)


def versions_of(names: tuple[str, ...]) -> dict[str, str]:
    """Each installed distribution's version, "not installed" where it is missing."""
    versions = {}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def package_versions(extra: tuple[str, ...] = ()) -> dict[str, str]:
    return {"doctor-rl": __version__, **versions_of((*_TRACKED_PACKAGES, *extra))}


@functools.cache
def host_cpu() -> str:
    """This host's CPU in one line: vendor, model, family / model numbers and its widest
    vector unit (``AuthenticAMD AMD EPYC (family 25, model 1), avx2, no avx512f``).

    Float results of the same torch code can differ between CPUs (other SIMD kernels),
    so a locally built dataset whose behaviour agent is a torch network reproduces byte
    for byte only on the same kind of CPU; builds record it."""
    import platform

    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor() or platform.machine() or "unknown"
    fields: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            break  # the first processor is enough
        key, _, value = line.partition(":")
        fields[key.strip()] = value.strip()
    flags = set(fields.get("flags", "").split())
    vector = ", ".join(
        flag if flag in flags else f"no {flag}" for flag in ("avx2", "avx512f") if flags
    )
    name = " ".join(v for v in (fields.get("vendor_id"), fields.get("model name")) if v)
    numbers = f"family {fields.get('cpu family', '?')}, model {fields.get('model', '?')}"
    return f"{name or platform.machine()} ({numbers})" + (f", {vector}" if vector else "")


def _git(*args: str) -> str:
    root = Path(__file__).resolve().parent
    done = subprocess.run(
        ["git", *args], cwd=root, capture_output=True, text=True, check=True, timeout=10
    )
    return done.stdout.strip()


@functools.cache
def code_version() -> str:
    """``<package version>+g<commit>[.dirty]`` from a git checkout, else the package version.

    Read once per process and kept: the code a process runs is the code it loaded, so a
    long sweep records the version it started with, not a later commit (or edit) of the
    checkout it was loaded from. The CLI reads it as it starts."""
    root = Path(__file__).resolve().parent
    try:
        commit = _git("rev-parse", "--short=12", "HEAD")
        # Dirty = the package's own source differs from the commit (docs do not count).
        dirty = bool(_git("status", "--porcelain", "--untracked-files=no", "--", str(root)))
    except (OSError, subprocess.SubprocessError):
        return __version__
    return f"{__version__}+g{commit}" + (".dirty" if dirty else "")
