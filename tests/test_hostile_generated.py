"""Generated hostile inputs (issue 25, item 6): bad datasets, bad configs and bad run
folders drawn at random from families of damage, each of which must be refused with the
project's contract — a clear error naming where, or on the command line one line on
stderr, exit status 2, and nothing left behind.

Our own generator (seeded, so a failure names a reproducible case): every mutation is
bad by construction (a type that violates the field's annotation, a truncated file, a
NaN, an array too short…), so "refused" is the only right answer. ``HOSTILE_CASES``
(environment) scales the number of cases per family; the default keeps the suite to a few
hundred cases in well under a minute.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file
from typer.testing import CliRunner

from doctor_rl.agent import Agent
from doctor_rl.cli import app
from doctor_rl.config import ModelConfig, TrainConfig
from doctor_rl.core.records import RecordError
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.loaders import load_hdf5, save_hdf5
from doctor_rl.data.normalization import Normalization
from doctor_rl.data.validate import DatasetError
from doctor_rl.methods import preset
from doctor_rl.train import Trainer

CASES = int(os.environ.get("HOSTILE_CASES", "100"))
# Every CLI_EVERY-th case also goes through the command line (one line, exit 2, nothing left).
CLI_EVERY = 10


def _refused_on_the_command_line(args: list[str], folder: Path) -> None:
    before = sorted(folder.rglob("*"))
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, (args, result.output)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert sorted(folder.rglob("*")) == before, "a refused command left files behind"


# ---------------------------------------------------------------------------- datasets
D4RL_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts")


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with h5py.File(path, "r") as file:
        return {key: file[key][()] for key in file}


def _write(path: Path, arrays: dict[str, Any], links: dict[str, Any] | None = None) -> None:
    with h5py.File(path, "w") as file:
        for key, value in arrays.items():
            if isinstance(value, str) and value == "group":
                file.create_group(key)
            else:
                file[key] = value
        for key, link in (links or {}).items():
            file[key] = link


def _damage_dataset(rng: np.random.Generator, arrays: dict[str, np.ndarray]) -> tuple[str, Any]:
    """One random damage of a good D4RL file's arrays; returns (family, links or None)."""
    n = arrays["rewards"].shape[0]
    family = str(
        rng.choice(
            [
                "missing key",
                "short array",
                "non-finite value",
                "wrong rank",
                "text array",
                "group for an array",
                "dangling link",
                "flag not 0 or 1",
                "rewards whose sum overflows",
                "open last episode",
                "no steps",
            ]
        )
    )
    key = str(rng.choice(D4RL_KEYS))
    links = None
    if family == "missing key":
        del arrays[key]
    elif family == "short array":
        arrays[key] = arrays[key][: int(rng.integers(0, n - 1))]
    elif family == "non-finite value":
        name = str(rng.choice(["observations", "actions", "rewards"]))
        flat = arrays[name].reshape(-1)
        flat[int(rng.integers(flat.size))] = rng.choice([np.nan, np.inf, -np.inf])
    elif family == "wrong rank":
        arrays[key] = np.zeros((n, 2, 2), np.float32)
    elif family == "text array":
        arrays[key] = np.array([b"x"] * n)
    elif family == "group for an array":
        arrays[key] = "group"  # type: ignore[assignment]
    elif family == "dangling link":
        del arrays[key]
        links = {key: h5py.SoftLink(f"/missing_{key}")}
    elif family == "flag not 0 or 1":
        name = str(rng.choice(["terminals", "timeouts"]))
        flags = arrays[name].astype(np.int64)
        flags[int(rng.integers(n))] = int(rng.choice([2, -1, 7]))
        arrays[name] = flags
    elif family == "rewards whose sum overflows":
        arrays["rewards"] = np.full(n, 3e38, np.float32)
    elif family == "open last episode":
        arrays["terminals"][-1] = False
        arrays["timeouts"][-1] = False
    else:  # no steps
        for name in D4RL_KEYS:
            arrays[name] = arrays[name][:0]
        arrays.pop("next_observations", None)
    return family, links


@pytest.fixture(scope="module")
def good_file(tmp_path_factory: pytest.TempPathFactory, tiny_maze: EpisodeDataset) -> Path:
    small = EpisodeDataset.from_episodes(list(tiny_maze.episodes())[:6], source="test")
    return save_hdf5(small, tmp_path_factory.mktemp("good") / "good.hdf5")


@pytest.mark.parametrize("seed", range(CASES))
def test_a_generated_bad_dataset_is_refused(seed: int, good_file: Path, tmp_path: Path) -> None:
    rng = np.random.default_rng([25, 1, seed])
    arrays = _arrays(good_file)
    family, links = _damage_dataset(rng, arrays)
    path = tmp_path / "bad.hdf5"
    _write(path, arrays, links)
    task = "maze2d-umaze" if rng.random() < 0.5 else None
    with pytest.raises(DatasetError) as refused:
        load_hdf5(path, task)
    assert str(path) in str(refused.value), (family, refused.value)
    if seed % CLI_EVERY == 0:
        _refused_on_the_command_line(["data", "validate", str(path)], tmp_path)


# ---------------------------------------------------------------------------- configs
def _bad_value(rng: np.random.Generator, kind: Any) -> Any:
    """A JSON value that the annotation ``kind`` does not admit."""
    origin = typing.get_origin(kind)
    options: list[Any] = [[1, 2], {"a": 1}, "not a value"]
    if kind is str or origin is typing.Literal:
        options = [3, [1], {"a": 1}, True] + (["not-a-choice"] if origin is typing.Literal else [])
    elif kind is bool:
        options = ["yes", 1, None, [True]]
    elif kind in (int, float):
        options = ["3", None, [1], float("nan"), float("inf")] + (
            [1.5, True] if kind is int else []
        )
    elif origin in (typing.Union, types.UnionType):
        options = [[1, 2, 3], {"a": 1}] if type(None) in typing.get_args(kind) else options
    elif origin is tuple:
        options = ["(0.9, 0.999)", 0.5, [None], ["a"]]
    return options[int(rng.integers(len(options)))]


@pytest.mark.parametrize("seed", range(CASES))
def test_a_generated_bad_config_is_refused(seed: int) -> None:
    rng = np.random.default_rng([25, 2, seed])
    data = preset("tiny").to_dict()
    target: dict[str, Any] = data
    cls: type = TrainConfig
    if rng.random() < 0.3:
        target, cls = data["model"], ModelConfig
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.name != "model"]
    name = str(rng.choice(names))
    if rng.random() < 0.1:
        target[f"unknown_{name}"] = 1
    else:
        target[name] = _bad_value(rng, hints[name])
    with pytest.raises(ValueError, match=r"config"):
        TrainConfig.from_dict(json.loads(json.dumps(data)))


# ---------------------------------------------------------------------------- run folders
@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory, tiny_maze: EpisodeDataset) -> Path:
    run = tmp_path_factory.mktemp("run") / "run"
    Trainer(preset("tiny"), run, dataset=tiny_maze, progress=False).train()
    return run


def _damage_run(rng: np.random.Generator, run: Path) -> str:
    step = run / "checkpoints" / (run / "checkpoints" / "LATEST").read_text().strip()
    family = str(
        rng.choice(
            [
                "json field of the wrong type",
                "json not an object",
                "truncated tensors",
                "tensor with a NaN",
                "tensor of another shape",
                "missing file",
            ]
        )
    )
    records: dict[str, tuple[Path, type]] = {
        "config": (run / "config.json", TrainConfig),
        "normalization": (run / "normalization.json", Normalization),
    }
    if family == "json field of the wrong type":
        name = str(rng.choice(sorted(records)))
        path, cls = records[name]
        payload = json.loads(path.read_text())
        field = str(rng.choice(sorted(payload)))
        # each field's own annotation (an optional statistic may be null, a float not)
        kind = typing.get_type_hints(cls)[field]
        if name == "normalization" and field in ("state_mean", "state_std"):
            payload[field] = ["x"] * len(payload[field])
        elif name == "normalization" and field == "max_timestep":
            payload[field] = "late"
        elif field == "model":
            payload[field] = "a model"
        else:
            payload[field] = _bad_value(rng, kind)
        path.write_text(json.dumps(payload))
    elif family == "json not an object":
        path = run / str(rng.choice(["config.json", "normalization.json", "dataset.json"]))
        path.write_text(str(rng.choice(["[]", "3", '"x"', "{", ""])))
    elif family == "truncated tensors":
        path = step / "weights.safetensors"
        data = path.read_bytes()
        path.write_bytes(data[: int(rng.integers(0, len(data) - 1))])
    elif family in ("tensor with a NaN", "tensor of another shape"):
        path = step / "weights.safetensors"
        tensors = load_file(str(path))
        key = str(rng.choice(sorted(k for k in tensors if k.startswith("online."))))
        if family == "tensor with a NaN":
            flat = tensors[key].view(-1)
            flat[int(rng.integers(flat.numel()))] = float("nan")
        else:
            tensors[key] = torch.zeros(*(s + 1 for s in tensors[key].shape))
        save_file(tensors, str(path))
    else:
        victim = rng.choice(
            ["config.json", "normalization.json", "dataset.json", "weights.safetensors"]
        )
        (step / victim if victim == "weights.safetensors" else run / str(victim)).unlink()
    return family


@pytest.mark.parametrize("seed", range(CASES))
def test_a_generated_bad_run_folder_is_refused(seed: int, trained: Path, tmp_path: Path) -> None:
    rng = np.random.default_rng([25, 3, seed])
    run = tmp_path / "run"
    shutil.copytree(trained, run)
    family = _damage_run(rng, run)
    with pytest.raises((RecordError, FileNotFoundError)) as refused:
        Agent.load(run)
    assert str(run) in str(refused.value), (family, refused.value)
    if seed % CLI_EVERY == 0:
        args = ["eval", str(run), "--target-return", "1", "--episodes", "1", "--quiet"]
        _refused_on_the_command_line(args, tmp_path)


# ---------------------------------------------------------------------------- options
OPTION_CASES: list[tuple[list[str], str, Callable[[np.random.Generator], str]]] = [
    (["train", "--preset", "tiny", "--out", "{out}"], "--steps", lambda r: str(-r.integers(0, 9))),
    (["train", "--preset", "tiny", "--out", "{out}"], "--threads", lambda r: "0"),
    (["eval", "{out}"], "--target-return", lambda r: str(r.choice(["nan", "inf", "-inf"]))),
    (["eval", "{out}", "--target-return", "1"], "--episodes", lambda r: str(-r.integers(0, 9))),
    (["eval", "{out}", "--target-return", "1"], "--seed", lambda r: str(-r.integers(1, 9))),
    (["benchmark", "--out", "{out}"], "--seeds", lambda r: str(-r.integers(0, 9))),
    (["data", "build", "maze2d-umaze"], "--steps", lambda r: str(-r.integers(0, 9))),
    (["finetune", "{out}", "--out", "{out}/ft"], "--beta", lambda r: "nan"),
]


@pytest.mark.parametrize("seed", range(max(CASES // 5, len(OPTION_CASES))))
def test_a_generated_bad_option_is_refused_in_one_line(
    seed: int, tmp_path: Path, minari_root: Path
) -> None:
    rng = np.random.default_rng([25, 4, seed])
    base, option, value = OPTION_CASES[seed % len(OPTION_CASES)]
    out = tmp_path / "out"
    args = [a.replace("{out}", str(out)) for a in base] + [option, value(rng)]
    _refused_on_the_command_line(args, tmp_path)
    assert not minari_root.exists()


# ------------------------------------------------- every option of every command (issue 40)
def _all_commands(
    group: Any = app, prefix: tuple[str, ...] = ()
) -> list[tuple[tuple[str, ...], Any]]:
    found = []
    for command in group.registered_commands:
        found.append(((*prefix, command.name or command.callback.__name__), command.callback))
    for sub in group.registered_groups:
        found += _all_commands(sub.typer_instance, (*prefix, sub.name))
    return found


# What a command needs before its options (never reached: the options are checked first).
_POSITIONAL = {
    "eval": ["{out}/run"],
    "finetune": ["{out}/run"],
    "report": ["{out}"],
    "data build": ["maze2d-umaze"],
    "data info": ["maze2d-umaze"],
    "data validate": ["maze2d-umaze"],
    "experiment alignment-merge": ["{out}/a.json", "{out}/b.json"],
}


def _bad_values(name: str, hint: Any, function: str) -> list[str]:
    """Values of option ``name`` that its rule refuses, one per way of being wrong."""
    from doctor_rl.cli import options as rules

    kinds = set(typing.get_args(hint)) | {hint}
    bad: list[str] = []
    is_list = name in rules._LISTS or function in rules._LIST_IN.get(name, ())
    if is_list:
        bad += [",", " , "]
        kind = rules._LISTS.get(name, int if name == "num_candidates" else str)
        bad += ["1,nope"] if kind is not str else ["no-such-item"]
        if kind is float:
            bad += ["1,nan", "inf"]
        if kind is int:
            bad += ["2.5", "0"]
        return bad
    if int in kinds and name in rules._AT_LEAST:
        least = rules._AT_LEAST[name]
        most = rules._AT_MOST.get(name, rules.COUNT_MAX)
        bad += [str(least - 1), str(most + 1), str(2**70)]
    elif float in kinds:
        bad += ["nan", "inf", "-inf"]
        if name in rules._RANGES:
            low, high, low_in, high_in = rules._RANGES[name]
            bad.append(str(low - 1) if low_in else str(low))
            if high != float("inf"):
                bad.append(str(high + 1) if high_in else str(high))
    elif str in kinds and name in rules._CHOICES:
        bad += ["no-such-choice", ""]
    elif str in kinds and name in rules._NOT_EMPTY:
        bad += ["", "  "]
    return bad


def _option_cases() -> list[tuple[tuple[str, ...], str, str, str]]:
    import typer

    from doctor_rl.cli.options import flag

    cases = []
    for name, callback in _all_commands():
        function = getattr(callback, "__wrapped__", callback)
        extras = typing.get_type_hints(function, include_extras=True)
        for option, hint in typing.get_type_hints(function).items():
            arguments = [
                m
                for m in getattr(extras[option], "__metadata__", ())
                if isinstance(m, typer.models.ArgumentInfo)
            ]
            if option in ("return", "out") or arguments:
                continue  # positional arguments and --out: cases of their own families
            for value in _bad_values(option, hint, function.__name__):
                cases.append((name, flag(option), value, function.__name__))
    return cases


ALL_OPTION_CASES = _option_cases()


@pytest.mark.parametrize(
    ("command", "option", "value", "function"),
    ALL_OPTION_CASES,
    ids=[f"{' '.join(c)} {o}={v!r}" for c, o, v, _ in ALL_OPTION_CASES],
)
def test_every_option_of_every_command_refuses_its_bad_values(
    command: tuple[str, ...],
    option: str,
    value: str,
    function: str,
    tmp_path: Path,
    minari_root: Path,
) -> None:
    """Before any work, on every path (a benchmark's --dry-run too): one line that names
    the option, exit 2, nothing written."""
    out = tmp_path / "out"
    positional = [a.replace("{out}", str(out)) for a in _POSITIONAL.get(" ".join(command), [])]
    args = [*command, *positional, f"{option}={value}"]
    if command == ("benchmark",):
        args.append("--dry-run")
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, (args, result.output)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), (args, result.stderr)
    assert option in lines[0], (args, lines[0])
    assert not out.exists() and not minari_root.exists()


def test_the_option_family_covers_every_command_with_a_number_or_text_option() -> None:
    covered = {c for c, *_ in ALL_OPTION_CASES}
    for name, callback in _all_commands():
        function = getattr(callback, "__wrapped__", callback)
        kinds = {
            k
            for option, hint in typing.get_type_hints(function).items()
            if option not in ("return", "out")
            for k in (*typing.get_args(hint), hint)
        }
        if kinds & {int, float}:
            assert name in covered, name
