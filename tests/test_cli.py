from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from doctor_rl.cli import app


def test_build_info_list(minari_root: Path) -> None:
    runner = CliRunner()
    built = runner.invoke(
        app, ["data", "build", "maze2d-umaze", "--steps", "2500", "--seed", "2", "--quiet"]
    )
    assert built.exit_code == 0, built.output
    assert "wrote doctor-rl/maze2d-umaze-v0" in built.output
    info = runner.invoke(app, ["data", "info", "maze2d-umaze", "--json"])
    assert info.exit_code == 0, info.output
    payload = json.loads(info.output[info.output.index("{") :])
    assert payload["steps"] == 2500 and payload["seed"] == 2
    assert payload["label"] == "D4RL-style (local)"
    assert payload["return_min"] <= payload["return_mean"] <= payload["return_max"]
    listing = runner.invoke(app, ["data", "list"])
    assert "doctor-rl/maze2d-umaze-v0" in listing.output
    rows = {line.split()[0]: line for line in listing.output.splitlines()[1:] if line.strip()}
    # What `data build` can make is listed as buildable, Adroit (no recipe) as load only.
    assert "missing (buildable)" in rows["hopper-medium-replay"], listing.output
    assert "missing (buildable)" in rows["maze2d-large"], listing.output
    assert "missing (load only)" in rows["pen-cloned"], listing.output
    again = runner.invoke(app, ["data", "build", "maze2d-umaze", "--steps", "2500", "--quiet"])
    assert again.exit_code == 2 and "--force" in again.output


def test_help_shows_the_extras_to_install() -> None:
    """Square brackets in help text are rich markup unless escaped: the extra stays."""
    shown = CliRunner().invoke(app, ["data", "build", "--help"], terminal_width=200)
    assert shown.exit_code == 0 and 'pip install "doctor-rl[behaviour]"' in shown.output


def test_unknown_task_and_missing_dataset_exit_2(minari_root: Path) -> None:
    runner = CliRunner()
    unknown = runner.invoke(app, ["data", "build", "maze3d"])
    assert unknown.exit_code == 2 and "--task must be one of maze2d-umaze" in unknown.output
    assert "got 'maze3d'" in unknown.output
    missing = runner.invoke(app, ["data", "info", "maze2d-large"])
    assert missing.exit_code == 2 and "doctor-rl data build maze2d-large" in missing.output


def test_console_script_runs() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "doctor_rl.cli", "tasks"], capture_output=True, text=True, check=True
    )
    assert "maze2d-umaze" in result.stdout and "Hopper-v5" in result.stdout


def test_import_is_light() -> None:
    code = (
        "import sys, doctor_rl, doctor_rl.data, doctor_rl.tasks; "
        "print(sorted(m for m in ('torch', 'gymnasium', 'minari', 'h5py') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "[]"
