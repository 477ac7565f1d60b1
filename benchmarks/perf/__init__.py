"""Training-step, double-check and evaluation throughput (docs/results/perf/)."""
