"""Imports run one way (STYLE.md: dataset → windows → model → losses → trainer →
checkpoint → policy → evaluator → results): a module imports only from its own layer
or the ones below. Read from the source (every import, also those inside functions),
so a new upward import fails here, not in a reviewer's eye (issue 24)."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"

# Lowest first. A module not listed fails the test: say where a new one belongs.
LAYERS: list[tuple[str, set[str]]] = [
    (
        "base",
        {
            "doctor_rl._version",
            "doctor_rl.core",
            "doctor_rl.core.files",
            "doctor_rl.core.records",
            "doctor_rl.core.stats",
            "doctor_rl.core.provenance",
            "doctor_rl.tasks",
            "doctor_rl.envs",
            "doctor_rl.core.optimizer_state",
            "doctor_rl.core.devices",
        },
    ),
    ("data", {"doctor_rl.data"}),  # the package and everything in it
    (
        "model",
        {
            "doctor_rl.config",
            "doctor_rl.experimental_config",
            "doctor_rl.core.runtime_config",
            "doctor_rl.doctor.model",
            "doctor_rl.doctor.value",
            "doctor_rl.doctor.network",
            "doctor_rl.core.checkpoint",
            "doctor_rl.core.run_folder",
            "doctor_rl.core.run_guard",
        },
    ),
    (
        "methods",
        {
            "doctor_rl.history",
            "doctor_rl.doctor.selection",
            "doctor_rl.doctor.double_check",
            "doctor_rl.doctor",  # its method (Doctor, MTM); the rest is listed above
            "doctor_rl.dt",
            "doctor_rl.external",
            "doctor_rl.methods",
            "doctor_rl.train",
            "doctor_rl.agent",
            "doctor_rl.evaluate",
            "doctor_rl.finetune",
        },
    ),
    ("experiments", {"doctor_rl.experiments", "doctor_rl.cli", "doctor_rl"}),
]


def _module(path: Path) -> str:
    parts = path.relative_to(SRC).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _layer(module: str) -> int:
    best: tuple[int, int] | None = None  # (length of the matching name, layer)
    for index, (_, names) in enumerate(LAYERS):
        for name in names:
            if (module == name or module.startswith(name + ".")) and (
                best is None or len(name) > best[0]
            ):
                best = (len(name), index)
    assert best is not None, f"{module} is in no layer of tests/test_layers.py: add it"
    return best[1]


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        else:
            continue
        found.update(n for n in names if n == "doctor_rl" or n.startswith("doctor_rl."))
    return found


def test_no_module_imports_from_a_layer_above_its_own() -> None:
    upward = []
    for path in sorted((SRC / "doctor_rl").rglob("*.py")):
        module = _module(path)
        for imported in sorted(_imports(path)):
            if _layer(imported) > _layer(module):
                upward.append(
                    f"{module} ({LAYERS[_layer(module)][0]}) imports {imported} "
                    f"({LAYERS[_layer(imported)][0]})"
                )
    assert not upward, "upward imports:\n" + "\n".join(upward)


def test_the_check_sees_an_upward_import(tmp_path: Path) -> None:
    """The reader finds imports inside functions too (where most of ours are)."""
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from doctor_rl.experiments.metrics import spearman\n")
    assert _imports(probe) == {"doctor_rl.experiments.metrics"}
    assert _layer("doctor_rl.experiments.metrics") > _layer("doctor_rl.doctor.network")
    assert _layer("doctor_rl.data.behaviour") < _layer("doctor_rl.core.checkpoint")


# Issue 24: no source file over ~400 lines (the last three over it were split into
# the packages finetune/, data/behaviour/ and experiments/benchmark/).
MAX_LINES = 400


def test_no_source_file_grows_past_the_size_limit() -> None:
    too_long = []
    for path in sorted((SRC / "doctor_rl").rglob("*.py")):
        lines = len(path.read_text().splitlines())
        if lines > MAX_LINES:
            name = path.relative_to(SRC).as_posix()
            too_long.append(f"{name}: {lines} lines (limit {MAX_LINES})")
    assert not too_long, "split these files:\n" + "\n".join(too_long)
