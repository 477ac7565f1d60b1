"""The content hashes of the locally built datasets as recorded in docs/results/, and the
package versions they were made with.

A local build is reproducible byte for byte only on the same physics and the same
learners: MuJoCo 4.1.0 gives Hopper results that differ from 4.0.1's in the last digits
after one chunk of behaviour training, and the datasets then differ entirely (see
docs/datasets.md). ``constraints.txt`` at the repository root pins :data:`DATA_PACKAGES`
to these versions, and the README's install uses it. ``data build`` says, before and
after building, whether its result can be / is the recorded one and, when not, which
installed package differs; ``benchmark`` does the same when a rebuilt dataset's hash
differs from its cells'.

The recorded rows themselves (one per task and build mode) live in
:mod:`doctor_rl.data.recorded_builds`; this module holds the checks and re-exports them.
"""

from __future__ import annotations

from collections.abc import Mapping

from doctor_rl.core.provenance import host_cpu, versions_of
from doctor_rl.data.portable import BUILD_MODES, BuildMode
from doctor_rl.data.recorded_builds import (
    DATA_PACKAGES,
    PORTABLE,
    RECORDED_BUILDS,
    RECORDED_VERSIONS,
    RecordedBuild,
)
from doctor_rl.tasks import TASKS

__all__ = [
    "DATA_PACKAGES",
    "PORTABLE",
    "RECORDED_BUILDS",
    "RECORDED_VERSIONS",
    "RecordedBuild",
]


def installed_versions(packages: tuple[str, ...] = DATA_PACKAGES) -> dict[str, str]:
    return versions_of(packages)


def packages_for(task: str) -> tuple[str, ...]:
    """The data-changing packages a build of ``task`` uses: Maze2D runs Gymnasium-Robotics'
    point mass and a scripted controller; random locomotion data need no learner."""
    if task.startswith("maze2d"):
        return ("mujoco", "gymnasium", "gymnasium-robotics", "numpy")
    if task.endswith("-random"):
        return ("mujoco", "gymnasium", "numpy")
    return ("mujoco", "gymnasium", "stable-baselines3", "numpy", "torch")


def differing(versions: Mapping[str, str], build: RecordedBuild) -> dict[str, tuple[str, str]]:
    """package → (recorded, given) for each data-changing package ``build``'s task uses
    whose version in ``versions`` is not one known to give ``build``'s hash."""
    return {
        name: (RECORDED_VERSIONS[name], versions.get(name, "not recorded"))
        for name in packages_for(build.task)
        if not build.accepts(name, versions.get(name, "not recorded"))
    }


def describe(diff: Mapping[str, tuple[str, str]], side: str = "installed") -> str:
    """``mujoco 4.1.0 installed (recorded: 4.0.1), …`` for the packages in ``diff``."""
    side = f" {side}" if side else ""
    return ", ".join(
        f"{name} {given}{side} (recorded: {want})" for name, (want, given) in diff.items()
    )


def recorded_build(
    task: str, seed: int, steps: int | None, mode: BuildMode = "native"
) -> RecordedBuild | None:
    """The recorded build a ``data build`` with these arguments, in build mode ``mode``,
    should reproduce (``steps`` None = the task's default size), or None when no hash
    was recorded for them."""
    for build in RECORDED_BUILDS:
        if (
            build.task == task
            and build.seed == seed
            and steps in (None, build.steps)
            and mode in build.modes
        ):
            return build
    return None


def recorded_for_hash(task: str, content_hash: str) -> RecordedBuild | None:
    for build in RECORDED_BUILDS:
        if build.task == task and build.content_hash == content_hash:
            return build
    return None


def before_build(
    task: str, seed: int, steps: int | None, reduced_budget: bool, mode: BuildMode = "native"
) -> str | None:
    """One line for ``data build`` to print before it starts when its result cannot be the
    recorded dataset because a data-changing package differs; None when it can (or when
    nothing is recorded for these arguments)."""
    build = recorded_build(task, seed, steps, mode)
    if build is None or reduced_budget:
        return None
    diff = differing(installed_versions(), build)
    if not diff:
        return None
    return (
        f"note: {describe(diff)}, so this build may not reproduce the recorded {task} "
        f"(sha256 {build.content_hash[:12]}…); the README's install (`-c constraints.txt`) "
        "gives the recorded versions"
    )


def host_can_differ(task: str) -> bool:
    """Whether a build of ``task`` can give other bytes than the recorded build under the
    same package versions because the host's CPU differs: a locomotion recipe trains a
    torch network. Maze2D's has none, so there other bytes mean the recipe changed."""
    return task in TASKS and TASKS[task].family == "locomotion"


def after_build(
    task: str,
    seed: int,
    steps: int | None,
    reduced_budget: bool,
    content_hash: str,
    versions: Mapping[str, str],
    mode: BuildMode = "native",
) -> str | None:
    """One line for ``data build`` to print after building: the result is or is not the
    recorded dataset, and why not. None when nothing is recorded for these arguments."""
    if reduced_budget:
        return None
    build = recorded_build(task, seed, steps, mode)
    if build is None:
        other = next(
            (b for m in BUILD_MODES if (b := recorded_build(task, seed, steps, m))),
            None,
        )
        if other is None:
            return None
        return (
            f"note: no hash of a {mode} build of {task} is recorded yet; the recorded one "
            f"(sha256 {other.content_hash[:12]}…, {other.source}) was made in the "
            f"{' / '.join(other.modes)} mode, so other bytes are expected (docs/datasets.md)"
        )
    if content_hash == build.content_hash:
        return f"sha256 matches the recorded {task} ({build.source})"
    diff = differing(versions, build)
    if diff:
        why = f"because {describe(diff, 'was used')}"
    elif host_can_differ(task):
        why = (
            f"with the recorded package versions, on this host's CPU ({host_cpu()}). A "
            "locomotion build trains a torch network, and torch's float results can differ "
            "from one CPU to another: most likely this CPU is not the recording host's kind "
            "(docs/datasets.md). Cells trained on the recorded data cannot be extended "
            "with this data"
        )
    else:
        why = "with the recorded package versions (please report this: the recipe changed)"
    return (
        f"warning: sha256 {content_hash[:12]}… differs from the recorded {task} "
        f"({build.content_hash[:12]}…, {build.source}) {why}"
    )
