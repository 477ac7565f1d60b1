"""The infrastructure every method shares: atomic files and records (``files``,
``records``), provenance of results, checkpoints and optimizer state, run folders and
their writer lock, runtime settings, devices and small statistics. Nothing here knows a
method."""
