"""The methods, by name. ``METHODS``: the ones doctor-rl trains, one registered class
each (``doctor``, ``mtm``, ``dt``), which builds, trains, presets and acts. ``EXTERNAL``:
the baselines another library trains (d3rlpy's ``iql``, ``cql``, ``td3bc``, ``bc``, in
their own environment through :mod:`doctor_rl.external.d3rlpy_adapter`), which the
benchmark runs beside them under the same protocol. :func:`all_methods`: both, in the
order tables show them. A new method is a :class:`Method` subclass in its own package
and one :func:`register_method` call."""

from __future__ import annotations

from typing import Any

from doctor_rl.config import PRESETS, TrainConfig, apply_overrides
from doctor_rl.doctor.method import DoctorMethod, MTMMethod
from doctor_rl.dt.method import DTCheckMethod, DTMethod
from doctor_rl.external.d3rlpy_adapter import D3RLPY
from doctor_rl.methods.base import Method

METHODS: dict[str, Method] = {
    m.name: m for m in (DoctorMethod(), MTMMethod(), DTMethod(), DTCheckMethod())
}
EXTERNAL: dict[str, str] = {name: m.library for name, m in D3RLPY.items()}  # name → library


def register_method(method: Method) -> Method:
    """Register ``method`` under its ``name``: the config, the CLI's ``--method``
    choices, the trainer, the agent and the experiments then know it. A name taken
    already (ours or another library's) is refused."""
    if method.name in METHODS or method.name in EXTERNAL:
        raise ValueError(f"method {method.name!r} is registered already")
    METHODS[method.name] = method
    return method


def all_methods() -> tuple[str, ...]:
    """Every registered method, ours then the other libraries', in table order."""
    return (*METHODS, *EXTERNAL)


ALL_METHODS: tuple[str, ...] = all_methods()  # the built-in ones (the import-time registry)


def is_external(name: str) -> bool:
    """Whether ``name`` is trained by another library (and which is in ``EXTERNAL``);
    a ValueError naming every method for a name that is neither."""
    if name not in all_methods():
        raise ValueError(f"method must be one of {', '.join(all_methods())}, got {name!r}")
    return name in EXTERNAL


def get_method(name: str) -> Method:
    """The registered method ``name``; a ValueError listing the registered ones."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {name!r}") from None


def preset(
    name: str, task: str = "maze2d-umaze", method: str = "doctor", **overrides: Any
) -> TrainConfig:
    """The config of ``method`` at preset ``name`` (``paper``, ``cpu``, ``tiny``) on
    ``task``, with ``overrides``: TrainConfig fields, a ``model`` dict, and runtime
    settings by their own names (``threads=1``). The method owns its presets
    (:meth:`Method.preset`): MTM shares Doctor's (its TD loss is simply off); DT has its
    own at ``paper``."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset '{name}' ({', '.join(PRESETS)})")
    return apply_overrides(get_method(method).preset(name, task), overrides)


__all__ = [
    "ALL_METHODS",
    "EXTERNAL",
    "METHODS",
    "DTCheckMethod",
    "DTMethod",
    "DoctorMethod",
    "MTMMethod",
    "Method",
    "all_methods",
    "get_method",
    "is_external",
    "preset",
    "register_method",
]
