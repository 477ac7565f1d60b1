"""Scripts that measure, grouped by purpose; run each from the repository root as a
module, e.g. ``python -m benchmarks.perf.train_step``:

- ``benchmarks.data``: building the local datasets, checking their recorded hashes,
  the Maze2D reference scores (results in ``docs/results/datasets/``);
- ``benchmarks.perf``: training-step, double-check and evaluation throughput
  (``docs/results/perf/``);
- ``benchmarks.diagnostics``: what a trained run's value head and candidates do
  (``docs/results/diagnostics/``, ``docs/results/quickstart/stages/``,
  ``docs/results/e1_benchmark/``).

``benchmarks.paths`` says where the results go.
"""
