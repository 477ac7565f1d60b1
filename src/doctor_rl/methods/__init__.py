"""The methods doctor-rl trains, by name: one registered class each (``doctor``, ``mtm``,
``dt``). The baselines from d3rlpy train in their own library
(:mod:`doctor_rl.baselines.d3rlpy_adapter`) and are not here."""

from __future__ import annotations

from doctor_rl.methods.base import Method
from doctor_rl.methods.dt import DTMethod
from doctor_rl.methods.masked import DoctorMethod, MTMMethod

METHODS: dict[str, Method] = {m.name: m for m in (DoctorMethod(), MTMMethod(), DTMethod())}


def get_method(name: str) -> Method:
    """The registered method ``name``; a ValueError listing the registered ones."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}: one of {', '.join(METHODS)}") from None


__all__ = ["METHODS", "DTMethod", "DoctorMethod", "MTMMethod", "Method", "get_method"]
