"""Every command's numeric options are checked before anything runs: a count below its
minimum, a negative seed or a NaN / infinite float is refused in one line, exit 2, and
nothing is written (issue 25, families 4 and 5)."""

from __future__ import annotations

import typing
from pathlib import Path

import pytest
from typer.testing import CliRunner

from doctor_rl import cli
from doctor_rl.cli import app, options
from doctor_rl.cli.options import _AT_LEAST
from doctor_rl.doctor.double_check import DoubleCheckConfig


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
            "--value-design must be one of causal, paper, iql, got 'typo'",
        ),
        (
            ["experiment", "alignment", "--expectile", "1.5", "--out", "OUT"],
            "--expectile must be in (0, 1), got 1.5",
        ),
        (
            ["experiment", "alignment", "--candidate-history", "all", "--out", "OUT"],
            "--candidate-history must be one of current",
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
            "--mask-ratios must be a number, got 'all'",
        ),
        (["train", "--mask-ratios", "0", "--out", "OUT"], "--mask-ratios must be in (0, 1], got 0"),
        (
            ["benchmark", "--return-token", "pace", "--out", "OUT"],
            "--return-token must be one of return_to_go, average, got 'pace'",
        ),
        (
            ["train", "--return-token", "pace", "--out", "OUT"],
            "--return-token must be one of return_to_go, average, got 'pace'",
        ),
        (
            ["experiment", "alignment", "--return-token", "", "--out", "OUT"],
            "--return-token must be one of return_to_go, average, got ''",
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
        # issue 40: every option on every path, lists item by item, upper bounds, choices
        (
            ["benchmark", "--preset", "cpuu", "--dry-run"],
            "--preset must be one of paper, cpu, tiny",
        ),
        (["benchmark", "--tasks", ",", "--dry-run"], "--tasks lists nothing, got ','"),
        (
            ["benchmark", "--tasks", "maze2d-umaze,hopper-mediun", "--dry-run"],
            "--tasks must be one of",
        ),
        (["benchmark", "--methods", "doctor,iqll", "--dry-run"], "got 'iqll'"),
        (["benchmark", "--executor", "slurm", "--dry-run"], "--executor must be one of local, ray"),
        (
            ["experiment", "alignment", "--targets", "nan,1", "--out", "OUT"],
            "--targets must be a finite number, got nan",
        ),
        (
            ["experiment", "alignment", "--targets", "a,b", "--out", "OUT"],
            "--targets must be a number, got 'a'",
        ),
        (
            ["experiment", "alignment", "--num-candidates", "64,2.5", "--out", "OUT"],
            "--num-candidates must be a whole number, got '2.5'",
        ),
        (
            ["experiment", "alignment", "--remove-top", "0,100", "--out", "OUT"],
            "--remove-top must be in [0, 100), got 100",
        ),
        (["experiment", "alignment", "--grid", "log", "--out", "OUT"], "--grid must be one of"),
        (
            ["experiment", "alignment", "--discount", "1.5", "--out", "OUT"],
            "--discount must be in (0, 1], got 1.5",
        ),
        (
            ["eval", "RUN", "--target-return", "1", "--seed", str(2**70)],
            f"--seed must be at most {2**32 - 1}, got {2**70}",
        ),
        (
            ["train", "--task", "maze2d-umaze", "--steps", str(2**40), "--out", "OUT"],
            f"--steps must be at most {2**31 - 1}",
        ),
        (["train", "--task", "maze2d-umazee", "--out", "OUT"], "--task must be one of"),
        (["train", "--method", "ppo", "--out", "OUT"], "--method must be one of doctor, mtm"),
        (["eval", "RUN", "--target-return", "1", "--mode", "best"], "--mode must be one of"),
        (
            ["experiment", "online", "--explore", "max,greedy", "--out", "OUT"],
            "--explore must be one of boltzmann, max, single, got 'greedy'",
        ),
        (
            ["experiment", "compute", "--batch-sizes", "1e3,0", "--out", "OUT"],
            "--batch-sizes must be at least 1, got 0",
        ),
        (["train", "--device", "cuda:7", "--out", "OUT"], "--device 'cuda:7'"),
        (["train", "--device", "gpu", "--out", "OUT"], "--device 'gpu' is not a torch device"),
        (
            ["finetune", "RUN", "--top-fraction", "0", "--out", "OUT"],
            "--top-fraction must be in (0, 1], got 0",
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


def test_every_text_option_has_a_rule() -> None:
    """A text option is an enumeration, a list, a name that must not be empty, a device,
    or declared free text: a new one cannot reach a command unchecked."""
    for name, callback in _commands():
        hints = typing.get_type_hints(getattr(callback, "__wrapped__", callback))
        for option, hint in hints.items():
            if option != "return" and (hint is str or str in typing.get_args(hint)):
                ruled = (options._CHOICES, options._LISTS, options._LIST_IN, options._NOT_EMPTY)
                assert any(option in rules for rules in ruled) or option in (
                    *options.FREE_TEXT,
                    "device",
                ), f"{' '.join(name)} --{option}: no rule in doctor_rl.cli.options"


def test_every_enumeration_refuses_a_value_it_does_not_have() -> None:
    for _, callback in _commands():
        function = getattr(callback, "__wrapped__", callback)
        for option in typing.get_type_hints(function):
            if option in options._CHOICES:
                with pytest.raises(ValueError, match=f"{options.flag(option)} must be one of"):
                    options.check_options({option: "no-such-value"}, function.__name__)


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
