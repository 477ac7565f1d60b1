"""The recorded builds: every content hash of a locally built dataset recorded in
docs/results/, with the package versions and build modes it was made with. The checks
on them (what `data build` says before and after a build) are in :mod:`doctor_rl.data.recorded`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from doctor_rl.data.portable import BuildMode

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
        # built in the portable mode on an AMD EPYC host on 2026-12-22: the same hash
        # (random actions, no torch in the recipe; build_hashes_portable.json)
        modes=("native", "portable"),
    ),
    RecordedBuild(
        "walker2d-medium-replay",
        0,
        450_560,
        "a2291135cc65ab1fbf70673b3c1fb426b53a553dc62defd5fb048744561dd646",
        PORTABLE,
        # first recorded in the portable mode on an AMD EPYC host on 2026-12-22
        modes=("portable",),
    ),
    RecordedBuild(
        "walker2d-medium",
        0,
        1_000_000,
        "13d1153cc2654d3e5b9cb6ea64a3a9ae208ab1b9fb807a3f84de8673906cebba",
        PORTABLE,
        # first recorded in the portable mode on an AMD EPYC host on 2026-12-22
        modes=("portable",),
    ),
    RecordedBuild(
        "walker2d-expert",
        0,
        1_000_000,
        "75434b2943cf024f124d543ae949f7b4558c630ea6cddb88d9f2bf439129e3e0",
        PORTABLE,
        # first recorded in the portable mode on an AMD EPYC host on 2026-12-22
        modes=("portable",),
    ),
    RecordedBuild(
        "walker2d-medium-expert",
        0,
        2_000_000,
        "4b256f6d6e5fe9c0f1bf8db2c20f3c737e1197be5a0cf153332d4dee8d84fcc7",
        PORTABLE,
        # first recorded in the portable mode on an AMD EPYC host on 2026-12-22
        modes=("portable",),
    ),
    RecordedBuild(
        "halfcheetah-medium-replay",
        0,
        50_000,
        "46a77116d4a45d6ea33f2d38c4507ca614a8e9f54f13a5693e3f6ab2bc02957d",
        PORTABLE,
        # first recorded, in the portable mode, on AMD EPYC hosts 2026-12-23/24 (the SAC
        # agent's 40 chunks resumed across four sessions)
        modes=("portable",),
    ),
    RecordedBuild(
        "halfcheetah-medium",
        0,
        1_000_000,
        "78696425de4df694b8507fc69ec43988a7e29f2880222ccf4ddd1b3c31a20037",
        PORTABLE,
        # first recorded, in the portable mode, on AMD EPYC hosts 2026-12-23/24 (the SAC
        # agent's 40 chunks resumed across four sessions)
        modes=("portable",),
    ),
    RecordedBuild(
        "halfcheetah-random",
        0,
        1_000_000,
        "88258f488b779aad5adc28ef2edf616acd2e94404c712f320ef85d6613afbff9",
        PORTABLE,
        # first recorded, in the portable mode, on AMD EPYC hosts 2026-12-23/24 (the SAC
        # agent's 40 chunks resumed across four sessions)
        modes=("portable",),
    ),
    RecordedBuild(
        "halfcheetah-expert",
        0,
        1_000_000,
        "62f31841ec15e74bf08e8fec7c354c3fb0acf3e29836746a2aaeee5a19d51af3",
        PORTABLE,
        # first recorded, in the portable mode, on AMD EPYC hosts 2026-12-23/24 (the SAC
        # agent's 40 chunks resumed across four sessions)
        modes=("portable",),
    ),
    RecordedBuild(
        "halfcheetah-medium-expert",
        0,
        2_000_000,
        "0179c91e5fdbd7615f050f0c8c2cfaeac21d3f11bdd4854d8d320f3a7f908a8e",
        PORTABLE,
        # first recorded, in the portable mode, on AMD EPYC hosts 2026-12-23/24 (the SAC
        # agent's 40 chunks resumed across four sessions)
        modes=("portable",),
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
