"""The rules of every ``doctor-rl`` option, by name, and the one check that applies them.

:func:`check_options` runs before a command does anything, on every path of it (a
``--dry-run`` included): integers within their bounds, every float finite (and within
its range where the option has one), every item of a comma-separated list parsed and
checked the same way, and enumerations against what is registered. The message names
the option, the value and what is allowed. Ranges that need the task or the run (a
target return, a config field) are checked where those are known (``doctor_rl.tasks``,
``TrainConfig``, ``DoubleCheckConfig``)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, get_args

from doctor_rl.core.records import COUNT_MAX, SEED_MAX

# Above these an integer ends in another library's overflow ("Overflow when unpacking
# long long" for a seed of 2^70) or in a run that cannot finish (doctor_rl.core.records).

_AT_LEAST = {
    "seed": 0,
    "first_seed": 0,
    "warmup": 0,
    "updates_per_episode": 0,
    **{
        name: 1
        for name in (
            "steps",
            "seeds",
            "episodes",
            "eval_episodes",
            "num_candidates",
            "eval_num_candidates",
            "num_targets",
            "threads",
            "policy_steps",
            "checkpoint_every",
            "dataset_steps",
            "env_steps",
            "eval_every",
            "td_steps",
            "repeats",
            "batch_sizes",
            "report_at",
        )
    },
}
_AT_MOST = {"seed": SEED_MAX, "first_seed": SEED_MAX, "threads": 1024}

# Floats with a range of their own: (low, high, low included, high included).
_RANGES: dict[str, tuple[float, float, bool, bool]] = {
    "discount": (0.0, 1.0, False, True),
    "expectile": (0.0, 1.0, False, False),
    "top_fraction": (0.0, 1.0, False, True),
    "beta": (0.0, math.inf, True, False),
    "return_window": (0.0, math.inf, False, False),
    "return_window_fraction": (0.0, math.inf, True, False),
    "target_max_factor": (0.0, math.inf, False, False),
    "window_factor": (0.0, math.inf, False, False),
    "value_lr": (0.0, math.inf, False, False),
    "order_weight": (0.0, math.inf, True, False),
    "order_noise": (0.0, math.inf, True, False),
    "remove_top": (0.0, 100.0, True, False),
    "mask_ratios": (0.0, 1.0, False, True),
    "recon_weights": (0.0, math.inf, True, False),
}

# Options given as comma-separated text, and the kind of their items. A list that names
# nothing (``--tasks ,``) is refused.
_LISTS: dict[str, type] = {
    "targets": float,
    "remove_top": float,
    "batch_sizes": int,
    "report_at": int,
    "mask_ratios": float,
    "recon_weights": float,
    "tasks": str,
    "methods": str,
}
# Options that are a list in one command and a single value in another.
_LIST_IN = {
    "num_candidates": ("experiment_alignment", "experiment_compute"),
    "explore": ("experiment_online",),
}


def _presets() -> tuple[str, ...]:
    from doctor_rl.config import PRESETS

    return PRESETS


def _tasks() -> tuple[str, ...]:
    from doctor_rl.tasks import TASKS

    return tuple(TASKS)


def _methods(command: str) -> tuple[str, ...]:
    from doctor_rl.methods import METHODS, all_methods

    return all_methods() if command == "benchmark_command" else tuple(METHODS)


def _literal(module: str, name: str) -> Callable[[str], tuple[str, ...]]:
    """The values of the Literal ``name`` of ``doctor_rl.<module>``."""

    def allowed(_: str) -> tuple[str, ...]:
        from importlib import import_module

        return tuple(get_args(getattr(import_module(f"doctor_rl.{module}"), name)))

    return allowed


def _explore_rules() -> tuple[str, ...]:
    from doctor_rl.finetune.config import EXPLORE_RULES

    return tuple(EXPLORE_RULES)


def _windows() -> tuple[str, ...]:
    from doctor_rl.doctor import selection

    return tuple(selection._WINDOWS)


def _value_heads() -> tuple[str, ...]:
    from doctor_rl.doctor.value import VALUE_HEADS

    return tuple(VALUE_HEADS)


def _modes() -> tuple[str, ...]:
    from doctor_rl.cli._common import EVAL_MODES

    return EVAL_MODES


# Enumerations: option name → its allowed values (for the command).
_CHOICES: dict[str, Callable[[str], tuple[str, ...]]] = {
    "preset_name": lambda _: _presets(),
    "task": lambda _: _tasks(),
    "tasks": lambda _: _tasks(),
    "method": _methods,
    "methods": _methods,
    "value_design": lambda _: _value_heads(),
    "value_end": _literal("experimental_config", "ValueEnd"),
    "return_token": _literal("config", "ReturnToken"),
    "mode": lambda _: _modes(),
    "explore": lambda _: _explore_rules(),
    "candidate_history": lambda _: _windows(),
    "executor": lambda _: ("local", "ray"),
    "grid": lambda _: ("linear", "literature"),
}

# Text options that name a place or a thing: an empty one would silently mean the current
# folder (``--out ""``) or the default dataset (``--dataset ""``).
_NOT_EMPTY = ("out", "dataset", "task", "tasks", "methods", "run", "spec", "root", "path")


# Free text: a Ray address, a folder to publish to (checked where it is used).
FREE_TEXT = ("address", "publish")


def flag(name: str) -> str:
    """The command-line spelling of a parameter (``preset_name`` is ``--preset``)."""
    return "--" + {"preset_name": "preset", "as_json": "json"}.get(name, name).replace("_", "-")


def _number(option: str, value: Any, kind: type) -> float | int:
    """``value`` (text or a number) as ``kind``, or a message naming ``option``."""
    if isinstance(value, str):
        text = value.strip()
        what = "a whole number" if kind is int else "a number"
        try:
            number = float(text)
        except ValueError:
            raise ValueError(f"{option} must be {what}, got {value!r}") from None
        if kind is not int:
            return number
        if not number.is_integer():  # "1e4" is a whole number, "2.5" and "nan" are not
            raise ValueError(f"{option} must be {what}, got {value!r}")
        return int(text) if text.lstrip("+-").isdigit() else int(number)
    return value  # type: ignore[no-any-return]


def _check_number(name: str, option: str, value: float | int) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{option} must be a finite number, got {value}")
    least = _AT_LEAST.get(name)
    if isinstance(value, int) and least is not None:
        most = _AT_MOST.get(name, COUNT_MAX)
        if value < least:
            raise ValueError(f"{option} must be at least {least}, got {value}")
        if value > most:
            raise ValueError(f"{option} must be at most {most}, got {value}")
    if name in _RANGES:
        low, high, low_in, high_in = _RANGES[name]
        above = value >= low if low_in else value > low
        below = value <= high if high_in else value < high
        if not (above and below):
            bounds = f"{'[' if low_in else '('}{low:g}, {high:g}{']' if high_in else ')'}"
            raise ValueError(f"{option} must be in {bounds}, got {value:g}")


def _check_choice(name: str, option: str, value: str, command: str) -> None:
    if name not in _CHOICES:
        return
    allowed = _CHOICES[name](command)
    if value not in allowed:
        raise ValueError(f"{option} must be one of {', '.join(allowed)}, got {value!r}")


def parse_list(name: str, text: str, kind: type | None = None) -> list[Any]:
    """The items of the comma-separated option ``name``, parsed as ``kind`` (its
    registered kind by default), or a message naming the option and the bad item."""
    option = flag(name)
    kind = kind or _LISTS.get(name, float)
    items = [item.strip() for item in text.split(",") if item.strip()]
    if not items:
        raise ValueError(f"{option} lists nothing, got {text!r}")
    if kind is str:
        return items
    return [_number(option, item, kind) for item in items]


def check_options(options: dict[str, Any], command: str = "") -> None:
    """Refuse, in one line naming the option, the value and what is allowed: an integer
    out of its bounds, a float that is NaN, infinite or out of its range, a list item of
    either kind, an empty name, or a value an enumeration does not have. ``command`` is
    the function's name (where the allowed values depend on it)."""
    for name, value in options.items():
        option = flag(name)
        if isinstance(value, bool) or value is None:
            continue
        if isinstance(value, str) and name in _NOT_EMPTY and not value.strip():
            raise ValueError(f"{option} must not be empty")
        is_list = name in _LISTS or command in _LIST_IN.get(name, ())
        if isinstance(value, str) and is_list:
            kind = _LISTS.get(name, int if name == "num_candidates" else str)
            for item in parse_list(name, value, kind):
                if kind is str:
                    _check_choice(name, option, item, command)
                else:
                    _check_number(name, option, item)
            continue
        if isinstance(value, int | float):
            _check_number(name, option, value)
        elif name == "device" and options.get("executor") != "ray":  # Ray's workers have their own
            from doctor_rl.core.devices import torch_device

            torch_device(value, option)
        elif isinstance(value, str):
            _check_choice(name, option, value, command)
