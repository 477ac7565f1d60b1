"""The benchmark harness (paper Tables 1 / 3; METHOD.md §7–8, E1).

Every (task, method, seed) *cell* is trained and then evaluated: each saved checkpoint
is evaluated with the same protocol (10 episodes seeded 0…9, target = the training
data's max return, in return units and discounted as the run's tokens; Doctor with the
double check in alignment mode, MTM with its single return token, DT with its own
evaluation), and the
cell's result — every checkpoint's score, the last and the best checkpoint, the
dataset hash, config, seed, code version, wall times, the machine — is written to
``out/cells/<task>__<method>__s<seed>.json``. A cell whose JSON exists is skipped; a
cell stopped mid-training resumes from its checkpoint, and checkpoint evaluations
already done are reused (``out/runs/<cell>/eval/bench_*.json``).

Cells run through an executor: ``local`` (sequential, in this process) or ``ray``
(each cell a Ray task with one CPU, or one GPU with ``device="cuda"``, on a local or
remote Ray cluster; the output folder must be shared with the workers).
:func:`report` rebuilds ``benchmark.md`` / ``benchmark.json`` from the cell JSONs.
"""

from doctor_rl.experiments.benchmark.cells import (
    BENCHMARK_METHODS,
    Cell,
    Executor,
    cell_state,
    machine,
    plan_cells,
    run_cell,
)
from doctor_rl.experiments.benchmark.report import format_table, plot_curves, report
from doctor_rl.experiments.benchmark.sweep import (
    check_datasets,
    check_datasets_on,
    run_benchmark,
    run_cells,
)

__all__ = [
    "BENCHMARK_METHODS",
    "Cell",
    "Executor",
    "cell_state",
    "check_datasets",
    "check_datasets_on",
    "format_table",
    "machine",
    "plan_cells",
    "plot_curves",
    "report",
    "run_benchmark",
    "run_cell",
    "run_cells",
]
