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
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from doctor_rl.core.provenance import host_cpu, versions_of
from doctor_rl.data.portable import BUILD_MODES, BuildMode
from doctor_rl.tasks import TASKS

# The packages whose versions change a build's bytes (physics, environments, the
# behaviour learner and its tensors, random streams). Minari and h5py store the arrays
# but do not enter the content hash, which is computed over the arrays themselves.
DATA_PACKAGES = ("mujoco", "gymnasium", "gymnasium-robotics", "stable-baselines3", "numpy", "torch")

# The versions every recorded hash below was made with (docs/results/datasets/build_*.json,
# "package_versions").
RECORDED_VERSIONS: Mapping[str, str] = {
    "mujoco": "4.0.1",
    "gymnasium": "1.4.0",
    "gymnasium-robotics": "1.4.2",
    "stable-baselines3": "2.9.2",
    "numpy": "2.4.6",
    "torch": "2.13.0+cpu",
}


@dataclass(frozen=True)
class RecordedBuild:
    """``doctor-rl data build <task> --seed <seed>`` at the default size and behaviour
    budget gave ``content_hash`` with :data:`RECORDED_VERSIONS` installed."""

    task: str
    seed: int
    steps: int
    content_hash: str
    source: str  # the result file that recorded it
    # Other versions measured to give the same hash (package → versions).
    also_reproduced_with: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    # The build modes (doctor_rl.data.portable) measured to give this hash. The hashes
    # recorded before 0.4 were made in the native mode on an Intel Xeon (AVX-512) host.
    modes: tuple[BuildMode, ...] = ("native",)

    def accepts(self, package: str, version: str) -> bool:
        return version == RECORDED_VERSIONS[package] or version in self.also_reproduced_with.get(
            package, ()
        )


_HOPPER = "docs/results/datasets/build_locomotion_hopper.json"
_WALKER = "docs/results/datasets/build_locomotion_walker2d.json"
_MAZE = "docs/results/datasets/build_maze2d.json"
# Builds in the portable mode (check_build_hashes --record), one row per host CPU.
PORTABLE = "docs/results/datasets/build_hashes_portable.json"

RECORDED_BUILDS: tuple[RecordedBuild, ...] = (
    RecordedBuild(
        "hopper-medium-replay",
        0,
        122_880,
        "17d7d54c94925485837ab61d779fa80aa83817a3bbbbde94c2e293404b1fd40f",
        _HOPPER,
    ),
    RecordedBuild(
        "hopper-medium-replay",
        0,
        122_880,
        "e6857e080bdc6ff173ac756df2c157f54f2e3c28a2ec86d5a5d1643291890799",
        PORTABLE,
        # built in the portable mode on an AMD EPYC host, 2026-12-21
        modes=("portable",),
    ),
    RecordedBuild(
        "hopper-short-replay",
        0,
        163_840,
        "376b361a7aed74162b97cf6dc698ab1ecef4b8defd627d23ac3f56d9dea83e0b",
        # the main job's dataset; built 2026-12-18 with the pinned versions, and equal to
        # the first four chunks of the full hopper run's replay (same PPO, same seed)
        "docs/results/datasets/build_hashes_check_short_replay.json",
    ),
    RecordedBuild(
        "hopper-short-replay",
        0,
        163_840,
        "c6a3f8329bf128a8ca47a459eb2c1c3f0ee5e39c9a23f0cbcb52478857d109e3",
        PORTABLE,
        # the main job's data, built by the README command from a fresh clone in the
        # portable mode on an AMD EPYC host, 2026-12-21
        modes=("portable",),
    ),
    RecordedBuild(
        "hopper-medium",
        0,
        1_000_000,
        "f2beda9f297f9475c4528a3b211a1b1a7327fb6fdd4d029ec180094c235fe0f7",
        _HOPPER,
    ),
    RecordedBuild(
        "hopper-expert",
        0,
        1_000_000,
        "6bdcf4a286646a92d0f534fd92d781ba336e893409d1c2c2262058c8b97d3c8e",
        _HOPPER,
    ),
    RecordedBuild(
        "hopper-medium-expert",
        0,
        2_000_000,
        "f4ef32e798d5c71cbc077deba7baea90d1a24a6c3ad1b7912ba95224de2f47f9",
        _HOPPER,
    ),
    RecordedBuild(
        "hopper-medium",
        0,
        1_000_000,
        "e0c3e009f40bdae0c855a76b79bdca254d178c3a88a4b47ce92903055d107f72",
        PORTABLE,
        # first recorded in the portable mode on an AMD EPYC host on 2026-12-22, from the
        # behaviour agent whose hopper-medium-replay build gave its recorded portable hash
        modes=("portable",),
    ),
    RecordedBuild(
        "hopper-expert",
        0,
        1_000_000,
        "a042f0a5342cede4761678d798ac643714981f281f6f8d19c78d18ef840fadd0",
        PORTABLE,
        # first recorded in the portable mode on an AMD EPYC host on 2026-12-22, from the
        # behaviour agent whose hopper-medium-replay build gave its recorded portable hash
        modes=("portable",),
    ),
    RecordedBuild(
        "hopper-medium-expert",
        0,
        2_000_000,
        "fd2d2f6ab21359acdf8f4c2439a98e9b241c5d70067dd50e071a0c5bab9cbc89",
        PORTABLE,
        # first recorded in the portable mode on an AMD EPYC host on 2026-12-22, from the
        # behaviour agent whose hopper-medium-replay build gave its recorded portable hash
        modes=("portable",),
    ),
    RecordedBuild(
        "hopper-random",
        0,
        1_000_000,
        "85a12d6edbd063162687f5721ff25eabf81a63a9b6510072e450ad55ffd9da52",
        _HOPPER,
        # built in the portable mode on an AMD EPYC host on 2026-12-22: the same hash
        # (random actions, no torch in the recipe; build_hashes_portable.json)
        modes=("native", "portable"),
    ),
    RecordedBuild(
        "walker2d-medium-replay",
        0,
        327_680,
        "962fd9a3a660a3a95eec48a0bbeb2cfc1f7df4be546537acf225322019cbf779",
        _WALKER,
    ),
    RecordedBuild(
        "walker2d-medium",
        0,
        1_000_000,
        "5890d02ed3e0e22e35cde7ca55be10f4fc97cf34b7c9eeaecb1bd0d7327a2291",
        _WALKER,
    ),
    RecordedBuild(
        "walker2d-expert",
        0,
        1_000_000,
        "e3af6970e4b5d146c00dd5c2862fc0ab5a9a3f041ea7d2efd0774183991faafa",
        _WALKER,
    ),
    RecordedBuild(
        "walker2d-medium-expert",
        0,
        2_000_000,
        "90daf87a69158a61964275e720c6b3404e41169ecb02eaae31494dd5780f52cb",
        _WALKER,
    ),
    RecordedBuild(
        "walker2d-random",
        0,
        1_000_000,
        "70c06af4c258e32b626a8460baf0a459fafc22a70c9db0a3d73d5acae2a98815",
        _WALKER,
    ),
    RecordedBuild(
        "maze2d-umaze",
        0,
        1_000_000,
        "4bd0d1a5dda5c3f66a14f39881ff0a720099ab2067823a7604aaa1a081196f1c",
        _MAZE,
        # rebuilt with MuJoCo 4.1.0 on 2026-12-16: the same hash (the point mass has no
        # contacts; Hopper's differ after one chunk).
        also_reproduced_with={"mujoco": ("4.1.0",)},
        # built in the portable mode on an AMD EPYC host on 2026-12-21: the same hash
        # (no torch in the recipe; build_hashes_portable.json)
        modes=("native", "portable"),
    ),
    RecordedBuild(
        "maze2d-medium",
        0,
        2_000_000,
        "bb3248de3e189d91ad92ed4eb5d119aee65cb862b3f58aa56c433e72839772dc",
        "docs/results/datasets/build_hashes_check_maze2d.json",
        # built with MuJoCo 4.0.1 and 4.1.0 on 2026-12-16: the same hash
        also_reproduced_with={"mujoco": ("4.1.0",)},
        # built in the portable mode on an AMD EPYC host on 2026-12-21: the same hash
        # (no torch in the recipe; build_hashes_portable.json)
        modes=("native", "portable"),
    ),
    RecordedBuild(
        "maze2d-large",
        0,
        4_000_000,
        "818d84334a72d2ede9ed12a2d1b955e6f8b343997151ef69acc43a6e00969cf5",
        PORTABLE,
        # first recorded in the portable mode on an AMD EPYC host on 2026-12-21
        # (check_build_hashes --record). The native build of 2026-12-16 printed the same
        # first 12 digits (docs/datasets.md), but its full hash was not kept.
        modes=("portable",),
    ),
    RecordedBuild(
        "maze2d-umaze-dense",
        0,
        1_000_000,
        "ff6ee1bdf14fb3a1bde0545d0510d4339e20e7bae59b7c350ab021c83045b299",
        PORTABLE,
        # first recorded in the portable mode on an AMD EPYC host on 2026-12-22
        modes=("portable",),
    ),
    RecordedBuild(
        "maze2d-medium-dense",
        0,
        2_000_000,
        "42d3763fb6654bc97a134e4fa03097d1fee1d1b7584df84af681678d3781bb47",
        PORTABLE,
        # first recorded in the portable mode on an AMD EPYC host on 2026-12-22
        modes=("portable",),
    ),
    RecordedBuild(
        "maze2d-large-dense",
        0,
        4_000_000,
        "8d8cce15978da6469ee9081905593fcc86452803287b3cd3e2df6906a074b4b7",
        PORTABLE,
        # first recorded in the portable mode on an AMD EPYC host on 2026-12-22
        modes=("portable",),
    ),
)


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
