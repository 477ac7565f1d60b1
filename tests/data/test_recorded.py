"""The recorded dataset hashes, the package versions they belong to, and what `data build`
says when a build cannot be, or is not, the recorded one."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from doctor_rl.cli import app
from doctor_rl.core.provenance import host_cpu
from doctor_rl.data import recorded
from doctor_rl.data.recorded import (
    DATA_PACKAGES,
    RECORDED_BUILDS,
    RECORDED_VERSIONS,
    RecordedBuild,
    after_build,
    before_build,
    differing,
    installed_versions,
    packages_for,
    recorded_build,
)

ROOT = Path(__file__).resolve().parents[2]


def test_installed_data_packages_are_the_recorded_versions() -> None:
    """Fails when the installed physics / learner versions are not the ones the recorded
    hashes were made with: a rebuild would then give other data (MuJoCo 4.1.0 did)."""
    installed = installed_versions()
    wrong = {
        k: (RECORDED_VERSIONS[k], v) for k, v in installed.items() if v != RECORDED_VERSIONS[k]
    }
    assert not wrong, (
        f"installed {wrong} (package: (recorded, installed)); install with "
        "`pip install -e '.[dev]' -c constraints.txt`, or re-record the hashes"
    )


def test_constraints_file_pins_every_data_package_to_its_recorded_version() -> None:
    pins = dict(
        re.findall(r"^([A-Za-z0-9_.-]+)==(\S+)$", (ROOT / "constraints.txt").read_text(), re.M)
    )
    for name in DATA_PACKAGES:
        assert name in pins, f"constraints.txt does not pin {name}"
        assert RECORDED_VERSIONS[name].split("+")[0] == pins[name], name


def test_recorded_hashes_are_the_ones_the_result_files_hold() -> None:
    """Each recorded hash is in the result file it names, with the versions it names
    (a build_locomotion / build_maze2d file, or a check_build_hashes file, one row per
    package set it was rebuilt under)."""
    for build in RECORDED_BUILDS:
        result = json.loads((ROOT / build.source).read_text())
        rows = [r for r in result["rows"] if r["task"] == build.task and r["steps"] == build.steps]
        assert rows, build.task
        for row in rows:
            assert row.get("content_hash", row.get("rebuilt_hash")) == build.content_hash
            versions = row.get("installed_versions", result.get("package_versions"))
            assert not differing(versions, build), (build.task, versions)
        recorded = [r.get("installed_versions", result.get("package_versions")) for r in rows]
        assert any(
            all(v[k] == RECORDED_VERSIONS[k] for k in packages_for(build.task)) for v in recorded
        )


def test_every_portable_hash_is_in_the_portable_builds_file() -> None:
    """A hash recorded for the portable mode was built in that mode, on the host CPU the
    row names (docs/results/datasets/build_hashes_portable.json)."""
    rows = json.loads((ROOT / recorded.PORTABLE).read_text())["rows"]
    portable = [b for b in RECORDED_BUILDS if "portable" in b.modes]
    assert portable
    for build in portable:
        mine = [r for r in rows if r["task"] == build.task and r["seed"] == build.seed]
        assert mine, build.task
        assert all(r["build_mode"] == "portable" and r["host_cpu"] for r in mine)
        assert all(r["rebuilt_hash"] == build.content_hash for r in mine), build.task


def test_the_verdict_knows_the_build_mode(monkeypatch: pytest.MonkeyPatch) -> None:
    """Only a hash recorded for the build's mode is compared; otherwise the verdict says
    that none is recorded for this mode yet, naming the one that is. (hopper-medium as
    it was before its portable recording: its native row alone.)"""
    kept = tuple(
        b for b in RECORDED_BUILDS if b.task != "hopper-medium" or "portable" not in b.modes
    )
    monkeypatch.setattr(recorded, "RECORDED_BUILDS", kept)
    native_only = recorded_build("hopper-medium", 0, None, "native")
    assert native_only is not None and recorded_build("hopper-medium", 0, None, "portable") is None
    note = after_build("hopper-medium", 0, None, False, "ab" * 32, RECORDED_VERSIONS, "portable")
    assert note is not None and "no hash of a portable build of hopper-medium" in note
    assert native_only.content_hash[:12] in note and "native mode" in note
    maze = recorded_build("maze2d-umaze", 0, None, "portable")
    assert maze is not None and maze == recorded_build("maze2d-umaze", 0, None, "native")
    same = after_build(
        "maze2d-umaze", 0, None, False, maze.content_hash, RECORDED_VERSIONS, "portable"
    )
    assert same is not None and same.startswith("sha256 matches")


def _with(monkeypatch: pytest.MonkeyPatch, **versions: str) -> None:
    mine = {**RECORDED_VERSIONS, **{k.replace("_", "-"): v for k, v in versions.items()}}
    monkeypatch.setattr(recorded, "installed_versions", lambda packages=DATA_PACKAGES: mine)


def test_before_a_build_the_differing_package_is_named(monkeypatch: pytest.MonkeyPatch) -> None:
    _with(monkeypatch, mujoco="4.1.0")
    note = before_build("hopper-medium", 0, None, reduced_budget=False)
    assert note is not None and "mujoco 4.1.0 installed (recorded: 4.0.1)" in note
    assert "f2beda9f297f" in note and "constraints.txt" in note
    # Nothing recorded for another seed, size or a reduced behaviour budget.
    assert before_build("hopper-medium", 1, None, reduced_budget=False) is None
    assert before_build("hopper-medium", 0, 5000, reduced_budget=False) is None
    assert before_build("hopper-medium", 0, None, reduced_budget=True) is None
    # Maze2D's recorded hash was also measured under MuJoCo 4.1.0; SB3 is not used there.
    assert before_build("maze2d-umaze", 0, None, reduced_budget=False) is None
    _with(monkeypatch, stable_baselines3="not installed")
    assert before_build("maze2d-umaze", 0, None, reduced_budget=False) is None
    assert "stable-baselines3 not installed" in str(before_build("hopper-expert", 0, None, False))
    _with(monkeypatch)
    assert before_build("hopper-medium", 0, None, reduced_budget=False) is None


def test_after_a_build_the_verdict_names_the_package() -> None:
    build = recorded_build("hopper-medium", 0, 1_000_000)
    assert build is not None
    same = after_build("hopper-medium", 0, None, False, build.content_hash, RECORDED_VERSIONS)
    assert same is not None and same.startswith("sha256 matches the recorded hopper-medium")
    other = after_build(
        "hopper-medium", 0, None, False, "ab" * 32, {**RECORDED_VERSIONS, "mujoco": "4.1.0"}
    )
    assert other is not None and "mujoco 4.1.0 was used (recorded: 4.0.1)" in other
    puzzling = after_build("hopper-medium", 0, None, False, "ab" * 32, RECORDED_VERSIONS)
    assert puzzling is not None and "with the recorded package versions" in puzzling
    # Same packages, other bytes: for a torch-trained locomotion build, most likely the
    # host's CPU (2026-12-20: an AMD EPYC host rebuilt Hopper with other bytes); Maze2D
    # has no torch in its recipe, so there it is the recipe.
    assert f"on this host's CPU ({host_cpu()})" in puzzling and "recipe" not in puzzling
    maze = recorded_build("maze2d-umaze", 0, None)
    assert maze is not None
    odd = after_build("maze2d-umaze", 0, None, False, "ab" * 32, RECORDED_VERSIONS)
    assert odd is not None and "the recipe changed" in odd and "CPU" not in odd


def test_data_build_prints_the_verdict(minari_root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The CLI says, in one line each, what may differ before and what did after."""
    fake = RecordedBuild(
        "maze2d-umaze",
        0,
        300,
        "0" * 64,
        "docs/results/datasets/build_maze2d.json",
        modes=("portable",),  # what `data build` runs by default
    )
    monkeypatch.setattr(recorded, "RECORDED_BUILDS", (fake,))
    _with(monkeypatch, numpy="1.0.0")
    runner = CliRunner()
    shown = runner.invoke(app, ["data", "build", "maze2d-umaze", "--steps", "300", "--quiet"])
    assert shown.exit_code == 0, shown.output
    assert (
        "numpy 1.0.0 installed (recorded: 2.4.6), so this build may not reproduce" in shown.output
    )
    assert (
        "warning: sha256" in shown.output
        and "differs from the recorded maze2d-umaze" in shown.output
    )
    # The real hash, as recorded, is reported as a match.
    from doctor_rl.data.loaders import load_minari

    full = load_minari("doctor-rl/maze2d-umaze-v0").content_hash()
    monkeypatch.setattr(
        recorded, "RECORDED_BUILDS", (dataclasses.replace(fake, content_hash=full),)
    )
    _with(monkeypatch)
    again = runner.invoke(
        app, ["data", "build", "maze2d-umaze", "--steps", "300", "--quiet", "--force"]
    )
    assert again.exit_code == 0, again.output
    assert "sha256 matches the recorded maze2d-umaze" in again.output
    assert "may not reproduce" not in again.output


def test_benchmark_names_the_package_a_rebuilt_dataset_differs_in() -> None:
    from doctor_rl.experiments.benchmark.sweep import _why_rebuilt_differs

    build = recorded_build("hopper-medium", 0, None)
    assert build is not None
    cells = {build.content_hash: ["hopper-medium__dt__s0.json"]}
    built_with = {"doctor_rl": {"package_versions": {**RECORDED_VERSIONS, "mujoco": "4.1.0"}}}
    why = _why_rebuilt_differs("hopper-medium", cells, built_with)
    assert "mujoco 4.1.0 (recorded: 4.0.1)" in why
    assert _why_rebuilt_differs("hopper-medium", {"cd" * 32: ["x.json"]}, built_with) == ""
    same = {"doctor_rl": {"package_versions": dict(RECORDED_VERSIONS)}}
    assert _why_rebuilt_differs("hopper-medium", cells, same) == ""
    cpu = "AuthenticAMD AMD EPYC (family 25, model 1), avx2, no avx512f"
    host = {"doctor_rl": {"package_versions": dict(RECORDED_VERSIONS), "host_cpu": cpu}}
    assert f"recorded versions on {cpu}, most likely another kind of CPU" in (
        _why_rebuilt_differs("hopper-medium", cells, host)
    )
    maze = recorded_build("maze2d-umaze", 0, None)
    assert maze is not None  # no torch in Maze2D's recipe: the host is not the reason there
    assert _why_rebuilt_differs("maze2d-umaze", {maze.content_hash: ["m.json"]}, host) == ""


def _check_build_hashes() -> Any:
    """benchmarks/data/check_build_hashes.py, loaded as a module (benchmarks is no package
    the tests import)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "check_build_hashes", ROOT / "benchmarks" / "data" / "check_build_hashes.py"
    )
    assert spec is not None and spec.loader is not None
    check = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(check)
    return check


def test_the_hash_check_reads_the_behaviour_evaluations_of_a_portable_record() -> None:
    """check_build_hashes compares a rebuilt behaviour agent's per-chunk evaluations with
    the recorded build's: a build_locomotion record keeps them as a CSV, the portable
    record (a check file) in its task's row. Reading the latter used to raise KeyError
    after an hour's build."""
    check = _check_build_hashes()
    portable = json.loads((ROOT / recorded.PORTABLE).read_text())
    found = check._recorded_evaluations(portable, "hopper-medium-replay")
    assert found is not None and found[0]["chunk"] == "0"
    assert float(found[0]["return_mean"]) > 0
    assert check._recorded_evaluations(portable, "maze2d-umaze") is None
    locomotion = json.loads(
        (ROOT / "docs/results/datasets/build_locomotion_hopper.json").read_text()
    )
    assert check._recorded_evaluations(locomotion, "hopper-medium") == check._evaluations(
        locomotion["behaviour_evaluations_csv"]
    )


def test_the_hash_check_records_a_robot_with_no_record_yet(tmp_path: Path) -> None:
    """A robot's first recording (HalfCheetah has no build_locomotion file) has no
    recorded evaluations to compare: None, not FileNotFoundError after the build."""
    check = _check_build_hashes()
    missing = tmp_path / "build_locomotion_halfcheetah.json"
    assert check._source_evaluations(missing, "halfcheetah-medium-replay") is None
    found = check._source_evaluations(ROOT / recorded.PORTABLE, "hopper-medium-replay")
    assert found is not None and found[0]["chunk"] == "0"


def test_each_hash_check_row_names_the_run_that_made_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """build_hashes_portable.json gathers the rows of many runs: a new row names its own
    command and code version, and an earlier run's row keeps its own (the file's top level
    names only the latest run). The dataset is "already built": `data info` is faked."""
    import subprocess
    import sys

    check = _check_build_hashes()
    maze = recorded_build("maze2d-umaze", 0, None, "portable")
    assert maze is not None
    info = {"steps": maze.steps, "content_hash": maze.content_hash, "build_mode": "portable"}
    info["host_cpu"] = host_cpu()

    real_run = subprocess.run

    def fake_run(command: list[str], **kwargs: Any) -> subprocess.CompletedProcess[str]:
        if command[:3] != [*check.CLI[:3]]:
            return real_run(command, **kwargs)  # git, for the code version
        assert command[3:] == ["data", "info", "maze2d-umaze", "--json"], command
        return subprocess.CompletedProcess(command, 0, stdout=json.dumps(info), stderr="")

    out = tmp_path / "hashes.json"
    earlier = {"task": "hopper-medium", "seed": 0, "command": "an earlier run"}
    out.write_text(json.dumps({"command": "an earlier run", "rows": [earlier]}))
    monkeypatch.setattr(check.subprocess, "run", fake_run)
    argv = ["check", "--tasks", "maze2d-umaze", "--minari", str(tmp_path), "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    check.main()
    rows = json.loads(out.read_text())["rows"]
    assert rows[0] == earlier
    assert rows[1]["match"] is True and rows[1]["code_version"]
    assert rows[1]["command"].startswith(
        "python -m benchmarks.data.check_build_hashes --tasks maze2d-umaze"
    )
