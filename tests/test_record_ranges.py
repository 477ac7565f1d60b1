"""Every numeric field of every record is range-checked where the record is built, not
only its type (issue 40 item 3). A property over each dataclass's fields, drawn by
Hypothesis: a negative value (or zero, where zero means nothing), NaN or ±inf, or an
integer past any count a run can use, is refused with a message naming the field. A
negative ``context`` in a run's ``config.json`` passed here before and ended in a
traceback from ``torch.zeros`` during ``eval``."""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from doctor_rl.config import ExperimentalConfig, ModelConfig, RuntimeConfig, TrainConfig
from doctor_rl.core.records import from_record
from doctor_rl.data.normalization import Normalization
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.external.d3rlpy_adapter import BaselineConfig
from doctor_rl.finetune.config import FinetuneConfig
from doctor_rl.methods import preset

# Where a boundary value is allowed, by (record, field): zero, or any negative number
# (returns can be negative). Everything else must be positive.
ZERO_OK = {
    "TrainConfig": {"seed", "warmup_steps", "lr_floor", "weight_decay", "value_weight_decay"}
    | {"td_weight", "betas", "mask_mode_weights", "recon_weights"},
    "ExperimentalConfig": {"order_weight"},
    "ModelConfig": {"dropout"},
    "RuntimeConfig": {"keep_checkpoints"},
    "Normalization": {"max_timestep", "reward_mean_square", "return_variance"},
    "BaselineConfig": {"seed"},
    "DoubleCheckConfig": {"return_window_fraction", "beta"},
    "FinetuneConfig": {"updates_per_episode", "eval_seed", "seed", "beta"},
}
NEGATIVE_OK = {
    "Normalization": {"state_mean", "dataset_return_min", "dataset_return_max"}
    | {"dataset_return_median", "return_token_min", "return_token_max"},
    "FinetuneConfig": {"target_return", "eval_target"},
}
# Fields that are not numbers a user sets (dropped from the property).
NOT_NUMBERS = {"state_std"}  # checked by its own test (tests/test_run_folder.py)


def _normalization() -> dict[str, Any]:
    return dataclasses.asdict(
        Normalization(
            state_mean=[0.0, 1.0],
            state_std=[1.0, 2.0],
            return_scale=10.0,
            dataset_return_min=-1.0,
            dataset_return_max=10.0,
            dataset_return_median=3.0,
            return_token_min=-1.0,
            return_token_max=10.0,
            reward_mean_square=0.01,
            return_variance=0.2,
        )
    )


def _train() -> dict[str, Any]:
    return preset("tiny").to_dict()


# record name → (a valid JSON form, how it is built from one, the path to its fields)
RECORDS: dict[str, tuple[Callable[[], dict[str, Any]], Callable[[dict[str, Any]], Any], str]] = {
    "TrainConfig": (_train, lambda d: TrainConfig.from_dict(d, "config.json"), ""),
    "ModelConfig": (_train, lambda d: TrainConfig.from_dict(d, "config.json"), "model"),
    "RuntimeConfig": (_train, lambda d: TrainConfig.from_dict(d, "config.json"), "runtime"),
    "ExperimentalConfig": (
        _train,
        lambda d: TrainConfig.from_dict(d, "config.json"),
        "experimental",
    ),
    "Normalization": (
        _normalization,
        lambda d: from_record(Normalization, d, "normalization.json"),
        "",
    ),
    "BaselineConfig": (
        lambda: dataclasses.asdict(BaselineConfig(task="maze2d-umaze", method="iql")),
        lambda d: from_record(BaselineConfig, d, "config.json"),
        "",
    ),
    "DoubleCheckConfig": (
        lambda: dataclasses.asdict(DoubleCheckConfig()),
        lambda d: DoubleCheckConfig(**d),
        "",
    ),
    "FinetuneConfig": (
        lambda: dataclasses.asdict(FinetuneConfig()),
        lambda d: FinetuneConfig(**d).check(),
        "",
    ),
}
CLASSES = {
    "TrainConfig": TrainConfig,
    "ModelConfig": ModelConfig,
    "RuntimeConfig": RuntimeConfig,
    "ExperimentalConfig": ExperimentalConfig,
    "Normalization": Normalization,
    "BaselineConfig": BaselineConfig,
    "DoubleCheckConfig": DoubleCheckConfig,
    "FinetuneConfig": FinetuneConfig,
}


def _kind(hint: Any) -> tuple[type, bool] | None:
    """(int or float, whether the field is a sequence of them), or None."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if hint in (int, float):
        return hint, False
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and len(args) == 1:
        return _kind(args[0])
    if typing.get_origin(hint) in (tuple, list) and args and args[0] in (int, float):
        return args[0], True
    return None


def _numeric_fields() -> list[tuple[str, str, type, bool]]:
    found = []
    for record, cls in CLASSES.items():
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            kind = _kind(hints[f.name])
            if kind is not None and f.name not in NOT_NUMBERS:
                found.append((record, f.name, *kind))
    return found


def _hostile(record: str, name: str, kind: type) -> st.SearchStrategy[Any]:
    zero_ok = name in ZERO_OK.get(record, set())
    negative_ok = name in NEGATIVE_OK.get(record, set())
    options: list[st.SearchStrategy[Any]] = []
    if kind is int:
        options.append(st.integers(min_value=2**33, max_value=2**80))
        if not negative_ok:
            options.append(st.integers(max_value=-1 if zero_ok else 0, min_value=-(2**80)))
    else:
        options.append(st.sampled_from([math.nan, math.inf, -math.inf]))
        if not negative_ok:
            high = -1e-12 if zero_ok else 0.0
            options.append(st.floats(max_value=high, min_value=-1e30, allow_nan=False))
    return st.one_of(options)


@pytest.mark.parametrize(("record", "name", "kind", "sequence"), _numeric_fields())
@settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_a_field_out_of_range_is_refused_naming_it(
    record: str, name: str, kind: type, sequence: bool, data: st.DataObject
) -> None:
    valid, build, nested = RECORDS[record]
    payload = valid()
    target = payload[nested] if nested else payload
    value = data.draw(_hostile(record, name, kind), label=f"{record}.{name}")
    if sequence:
        items = list(target[name])
        items[data.draw(st.integers(0, len(items) - 1), label="index")] = value
        value = items
    if kind is float and not sequence and isinstance(value, float) and value.is_integer():
        value = float(value)
    target[name] = value
    with pytest.raises(ValueError, match=name):
        build(payload)


def test_the_valid_records_are_accepted() -> None:
    """The property's starting points are valid (a refusal above is the field's)."""
    for valid, build, _ in RECORDS.values():
        build(valid())


def test_every_record_class_with_numbers_is_covered() -> None:
    assert {r for r, *_ in _numeric_fields()} == set(CLASSES)
    assert ("TrainConfig", "context", int, False) in _numeric_fields()
