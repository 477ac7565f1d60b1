"""Baselines trained and evaluated by the same data layer, trainer and evaluator.

- ``dt``: Decision Transformer (Chen et al., 2021), :mod:`doctor_rl.baselines.dt`.
- ``mtm``: Doctor's own model without the value head's loss and without the double
  check (a single return token) — no code of its own: ``TrainConfig.method = "mtm"``
  switches the TD loss off in :func:`doctor_rl.doctor.joint_loss` and the agent
  evaluates with one candidate.
"""
