"""Every command's numeric options are checked before anything runs: a count below its
minimum, a negative seed or a NaN / infinite float is refused in one line, exit 2, and
nothing is written (issue 25, families 4 and 5)."""

from __future__ import annotations

import typing
from pathlib import Path

import pytest
from typer.testing import CliRunner

from doctor_rl import cli
from doctor_rl.cli import app
from doctor_rl.cli._common import _AT_LEAST
from doctor_rl.double_check import DoubleCheckConfig


def _commands(group: typing.Any = app, prefix: tuple[str, ...] = ()) -> typing.Iterator[typing.Any]:
    for command in group.registered_commands:
        yield (*prefix, command.name or command.callback.__name__), command.callback
    for sub in group.registered_groups:
        yield from _commands(sub.typer_instance, (*prefix, sub.name))


def test_every_command_is_guarded_and_every_int_option_has_a_minimum() -> None:
    """A new command or option cannot slip past the checks unnoticed."""
    for name, callback in _commands():
        hints = typing.get_type_hints(getattr(callback, "__wrapped__", callback))
        options = {k: v for k, v in hints.items() if k != "return"}
        if options:
            assert hasattr(callback, "__wrapped__"), f"{name} is not wrapped by _clean_errors"
        for option, hint in options.items():
            if int in typing.get_args(hint) or hint is int:
                assert option in _AT_LEAST, f"{' '.join(name)} --{option}: no minimum in _AT_LEAST"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["data", "build", "maze2d-umaze", "--steps", "0"], "--steps must be at least 1, got 0"),
        (
            ["data", "build", "hopper-medium", "--policy-steps", "-5"],
            "--policy-steps must be at least 1",
        ),
        (
            ["train", "--task", "maze2d-umaze", "--steps", "-5", "--out", "OUT"],
            "--steps must be at least 1",
        ),
        (
            ["train", "--task", "maze2d-umaze", "--threads", "0", "--out", "OUT"],
            "--threads must be at least 1",
        ),
        (
            ["eval", "RUN", "--target-return", "nan"],
            "--target-return must be a finite number, got nan",
        ),
        (
            ["eval", "RUN", "--target-return", "-inf"],
            "--target-return must be a finite number, got -inf",
        ),
        (["eval", "RUN", "--target-score", "inf"], "--target-score must be a finite number"),
        (
            ["eval", "RUN", "--target-return", "1", "--seed", "-1"],
            "--seed must be at least 0, got -1",
        ),
        (
            ["eval", "RUN", "--target-return", "1", "--num-candidates", "0"],
            "--num-candidates must be at least 1",
        ),
        (
            ["eval", "RUN", "--target-return", "1", "--episodes", "0"],
            "--episodes must be at least 1",
        ),
        (
            ["eval", "RUN", "--target-return", "1", "--offset", "nan", "--mode", "offset"],
            "--offset must be a finite number",
        ),
        (["finetune", "RUN", "--beta", "nan", "--out", "OUT"], "--beta must be a finite number"),
        (
            ["experiment", "alignment", "--value-design", "typo", "--out", "OUT"],
            "value_design must be one of causal, paper, iql, got 'typo'",
        ),
        (
            ["experiment", "alignment", "--expectile", "1.5", "--out", "OUT"],
            "expectile must be in (0, 1) or None, got 1.5",
        ),
        (
            ["experiment", "alignment", "--candidate-history", "all", "--out", "OUT"],
            "candidate_history must be one of the registered windows current",
        ),
        (["benchmark", "--seeds", "0", "--out", "OUT"], "--seeds must be at least 1, got 0"),
        (
            ["experiment", "alignment", "--first-seed", "-1", "--out", "OUT"],
            "--first-seed must be at least 0, got -1",
        ),
        (["benchmark", "--steps", "-3", "--out", "OUT"], "--steps must be at least 1, got -3"),
        (["train", "--task", "maze2d-umaze", "--out", ""], "--out must not be empty"),
        (
            ["train", "--mask-ratios", "1.0,all", "--out", "OUT"],
            "--mask-ratios must be comma-separated numbers, got '1.0,all'",
        ),
        (["train", "--mask-ratios", "0", "--out", "OUT"], "mask_ratios must be keep ratios"),
        (
            ["benchmark", "--return-token", "pace", "--out", "OUT"],
            "model.return_token must be 'return_to_go' or 'average', got 'pace'",
        ),
        (
            ["train", "--return-token", "pace", "--out", "OUT"],
            "model.return_token must be 'return_to_go' or 'average', got 'pace'",
        ),
        (
            ["experiment", "alignment", "--return-token", "", "--out", "OUT"],
            "model.return_token must be 'return_to_go' or 'average', got ''",
        ),
        (
            ["benchmark", "--recon-weights", "0,1", "--out", "OUT"],
            "recon_weights must be three finite non-negative weights",
        ),
        (
            ["experiment", "alignment", "--recon-weights", "0,0,0", "--out", "OUT"],
            "recon_weights must be three finite non-negative weights",
        ),
        (
            ["train", "--task", "maze2d-umaze", "--dataset", " ", "--out", "OUT"],
            "--dataset must not be empty",
        ),
    ],
)
def test_bad_numbers_are_refused_in_one_line_and_leave_nothing(
    args: list[str], message: str, tmp_path: Path, minari_root: Path
) -> None:
    args = [
        a.replace("OUT", str(tmp_path / "out")).replace("RUN", str(tmp_path / "run")) for a in args
    ]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert lines == [f"error: {lines[0].removeprefix('error: ')}"] and message in lines[0], (
        result.output
    )
    assert not (tmp_path / "out").exists() and not minari_root.exists()


@pytest.mark.parametrize(
    ("field", "value", "allowed"),
    [
        ("num_candidates", 0, "an integer ≥ 1"),
        ("return_window", float("nan"), "a finite number > 0"),
        ("return_window", -1.0, "a finite number > 0"),
        ("beta", float("inf"), "finite and ≥ 0"),
        ("mode", "best", "one of the registered rules alignment"),
        ("candidate_history", "all", "one of the registered windows current"),
    ],
)
def test_double_check_config_refuses_bad_values(field: str, value: object, allowed: str) -> None:
    with pytest.raises(ValueError, match=f"DoubleCheckConfig.{field} must be {allowed}"):
        DoubleCheckConfig(**{field: value})  # type: ignore[arg-type]


def test_check_options_lets_good_values_through() -> None:
    cli.check_options({"steps": 1, "seed": 0, "target_return": -3.5, "flag": True, "x": None})


@pytest.mark.parametrize(
    "args",
    [
        ["benchmark", "--tasks", "nope", "--methods", "doctor", "--out", "OUT"],
        ["benchmark", "--tasks", "maze2d-umaze", "--methods", "doctor", "--out", "OUT"],
        ["experiment", "alignment", "--task", "maze2d-umaze", "--preset", "tiny", "--out", "OUT"],
        ["experiment", "online", "--task", "maze2d-umaze", "--out", "OUT"],
        ["experiment", "compute", "--preset", "nope", "--out", "OUT"],
    ],
)
def test_a_command_refused_after_creating_its_output_folder_removes_it(
    args: list[str], tmp_path: Path, minari_root: Path
) -> None:
    """These created --out (and folders inside it) before finding the task, method,
    dataset or preset bad, and left them behind."""
    out = tmp_path / "new" / "out"
    result = CliRunner().invoke(app, [a.replace("OUT", str(out)) for a in args])
    assert result.exit_code == 2, result.output
    assert result.output.startswith("error: ")
    assert list(tmp_path.iterdir()) == []


def test_a_refused_command_keeps_trained_work_in_a_folder_it_did_not_create(
    tmp_path: Path, minari_root: Path
) -> None:
    out = tmp_path / "bench"
    (out / "cells").mkdir(parents=True)
    (out / "cells" / "maze2d-umaze__doctor__s0.json").write_text("{}")
    result = CliRunner().invoke(
        app, ["benchmark", "--tasks", "nope", "--methods", "doctor", "--out", str(out)]
    )
    assert result.exit_code == 2
    assert (out / "cells" / "maze2d-umaze__doctor__s0.json").is_file()
    assert cli._would_create(str(tmp_path / "a" / "b")) == (tmp_path / "a").absolute()
    assert cli._would_create(str(out)) is None
