"""Reading the JSON records of a run folder (``config.json``, ``normalization.json``,
``dataset.json``, a checkpoint's ``state.json``) into typed dataclasses, refusing what
does not fit in one line that names the file, the field, the value and what is allowed.

Every field is checked against its annotation before the dataclass is built: a string
where a number belongs, a NaN, a list of the wrong length or an unknown field is an
error here, not a ``TypeError`` three calls later or a model silently built wrong.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints


class RecordError(ValueError):
    """A JSON record of a run folder that cannot be used; the message says where."""


T = TypeVar("T")


def read_json_object(path: Path) -> dict[str, Any]:
    """``path`` parsed as one JSON object, or a :class:`RecordError` naming the file."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise RecordError(f"{path}: missing (a run folder needs it)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordError(f"{path}: cannot be read ({type(exc).__name__}: {exc})") from None
    try:
        payload = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RecordError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(payload, dict):
        raise RecordError(f"{path}: must hold a JSON object, not a {type(payload).__name__}")
    return payload


def _describe(kind: Any) -> str:
    origin = get_origin(kind)
    if kind is bool:
        return "true or false"
    if kind is int:
        return "an integer"
    if kind is float:
        return "a finite number"
    if kind is str:
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(str(a) for a in get_args(kind))
    if origin in (Union, types.UnionType):
        parts = [_describe(a) for a in get_args(kind) if a is not type(None)]
        return " or ".join(parts) + (" or null" if type(None) in get_args(kind) else "")
    if origin in (tuple, list):
        args = get_args(kind)
        if origin is tuple and args and args[-1] is not Ellipsis:
            return f"a list of {len(args)} × {_describe(args[0])}"
        return f"a list of {_describe(args[0]) if args else 'values'}"
    if origin is dict:
        return "a JSON object"
    if isinstance(kind, type) and dataclasses.is_dataclass(kind):
        return f"a JSON object of {kind.__name__} fields"
    return str(kind)


def _fits(kind: Any, value: Any) -> bool:
    origin = get_origin(kind)
    if kind is Any:
        return True
    if kind is bool:
        return isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if kind is float:
        return (
            isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        )
    if kind is str:
        return isinstance(value, str)
    if origin is Literal:
        return any(value == a and type(value) is type(a) for a in get_args(kind))
    if origin in (Union, types.UnionType):
        return any(_fits(a, value) for a in get_args(kind))
    if kind is type(None):
        return value is None
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            return False
        args = get_args(kind)
        if not args:
            return True
        if origin is tuple and args[-1] is not Ellipsis:
            return len(value) == len(args) and all(
                _fits(a, v) for a, v in zip(args, value, strict=True)
            )
        return all(_fits(args[0], v) for v in value)
    if origin is dict:
        return isinstance(value, dict)
    if dataclasses.is_dataclass(kind):
        return isinstance(value, dict)
    raise TypeError(f"records cannot check the annotation {kind!r}")


def from_record(
    cls: type[T],
    data: dict[str, Any],
    where: str,
    *,
    retired: dict[str, str] | None = None,
) -> T:
    """Build dataclass ``cls`` from ``data`` (a parsed JSON object), checking every field
    against its annotation; nested dataclasses are built the same way. ``where`` names the
    record in errors (a file, or ``file: field``). ``retired``: fields of older versions,
    with why they went."""
    if not isinstance(data, dict):
        raise RecordError(f"{where}: must be a JSON object, not a {type(data).__name__}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    retired = retired or {}
    old = sorted(set(data) & set(retired))
    if old:
        raise RecordError(
            f"{where}: config field '{old[0]}' is from an older doctor-rl ({retired[old[0]]}); "
            "retrain the run with this version"
        )
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise RecordError(
            f"{where}: unknown field{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} "
            f"(known: {', '.join(fields)})"
        )
    values: dict[str, Any] = {}
    for name, value in data.items():
        kind = hints[name]
        if not _fits(kind, value):
            raise RecordError(f"{where}: {name} must be {_describe(kind)}, got {json.dumps(value)}")
        if dataclasses.is_dataclass(kind) and isinstance(kind, type):
            value = from_record(kind, value, f"{where}: {name}")
        elif isinstance(value, list) and any(
            get_origin(a) is tuple for a in (kind, *get_args(kind))
        ):
            value = tuple(value)  # JSON has lists; a tuple field (or tuple | None) gets a tuple
        values[name] = value
    try:
        return cls(**values)
    except (ValueError, TypeError) as exc:
        raise RecordError(f"{where}: {exc}") from None


def require_keys(payload: dict[str, Any], where: Path | str, *dotted: str) -> dict[str, Any]:
    """``payload`` (a record read from ``where``) if it has every dotted field (``cell.task``
    is ``payload["cell"]["task"]``); else a :class:`RecordError` naming the file and the
    field, instead of a bare ``KeyError: 'cell'`` later on."""
    for name in dotted:
        node: Any = payload
        walked: list[str] = []
        for key in name.split("."):
            if not isinstance(node, dict):
                raise RecordError(f"{where}: {'.'.join(walked)} must be a JSON object")
            if key not in node:
                raise RecordError(f"{where}: field {name!r} is missing")
            node = node[key]
            walked.append(key)
    return payload


# Above this a count is no count a run can use (a torch / NumPy index overflows first).
COUNT_MAX = 2**31 - 1
SEED_MAX = 2**32 - 1  # NumPy's legacy seeding and Gymnasium's reset take at most this


def require_int(name: str, value: Any, least: int = 1, most: int = COUNT_MAX) -> None:
    """Refuse ``value`` unless it is an integer in [least, most], naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int) or not least <= value <= most:
        raise ValueError(f"{name} must be an integer in [{least}, {most}], got {value!r}")


def require_real(
    name: str,
    value: Any,
    low: float = -math.inf,
    high: float = math.inf,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> None:
    """Refuse ``value`` unless it is a finite number in the interval, naming ``name``."""
    ok = (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(value)
        and (value > low if low_open else value >= low)
        and (value < high if high_open else value <= high)
    )
    if not ok:
        interval = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise ValueError(f"{name} must be a finite number in {interval}, got {value!r}")


__all__ = [
    "COUNT_MAX",
    "SEED_MAX",
    "RecordError",
    "from_record",
    "read_json_object",
    "require_int",
    "require_keys",
    "require_real",
]
