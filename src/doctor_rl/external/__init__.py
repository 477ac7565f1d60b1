"""Methods another library trains: d3rlpy's IQL, CQL, TD3+BC and BC, run in their own
environment (d3rlpy pins gymnasium 1.0) by ``d3rlpy_adapter``, which starts
``d3rlpy_worker.py`` there to train and to act, under the benchmark's protocol."""
