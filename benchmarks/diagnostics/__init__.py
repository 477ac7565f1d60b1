"""What a trained run's value head and candidates do (docs/results/diagnostics/)."""
