"""The ``doctor-rl`` command line: one module per group of commands, the options and
checks they share in :mod:`doctor_rl.cli._common` and :mod:`doctor_rl.cli.options`."""

from __future__ import annotations

from importlib import import_module

from doctor_rl.cli._common import EVAL_MODES, EXIT_BAD_INPUT, _would_create, app
from doctor_rl.cli.options import check_options

# Importing a module registers its commands; ``--help`` lists them in this order.
for _module in ("training", "online", "sweeps", "data", "experiments"):
    import_module(f"doctor_rl.cli.{_module}")

__all__ = ["EVAL_MODES", "EXIT_BAD_INPUT", "_would_create", "app", "check_options", "main"]


def main() -> None:
    from doctor_rl.core.provenance import code_version

    code_version()  # the version of the code this process loads, before it can change
    app()
