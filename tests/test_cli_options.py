"""Every command's numeric options are checked before anything runs: a count below its
minimum, a negative seed or a NaN / infinite float is refused in one line, exit 2, and
nothing is written (issue 25, families 4 and 5)."""

from __future__ import annotations

import typing
from pathlib import Path

import pytest
from typer.testing import CliRunner

from doctor_rl import cli
from doctor_rl.cli import _AT_LEAST, app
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
        (["benchmark", "--seeds", "0", "--out", "OUT"], "--seeds must be at least 1, got 0"),
        (["benchmark", "--steps", "-3", "--out", "OUT"], "--steps must be at least 1, got -3"),
        (["train", "--task", "maze2d-umaze", "--out", ""], "--out must not be empty"),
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
        ("mode", "best", "one of alignment"),
        ("candidate_history", "all", "one of current"),
    ],
)
def test_double_check_config_refuses_bad_values(field: str, value: object, allowed: str) -> None:
    with pytest.raises(ValueError, match=f"DoubleCheckConfig.{field} must be {allowed}"):
        DoubleCheckConfig(**{field: value})  # type: ignore[arg-type]


def test_check_options_lets_good_values_through() -> None:
    cli.check_options({"steps": 1, "seed": 0, "target_return": -3.5, "flag": True, "x": None})
