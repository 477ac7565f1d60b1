"""Offline-to-online fine-tuning with the double check as the explorer (paper 3.3 Eq. 9,
4.3, C.2, D.1; METHOD.md §6). The authors did not release a working version of this.

``FineTuner(offline_run, out, FinetuneConfig()).run()``:

1. a trajectory replay buffer starts with the top ``top_fraction`` (5%) of the offline
   dataset's episodes by return;
2. one whole episode is rolled out with the exploration policy — the double check
   with Boltzmann selection ``π(a_i) ∝ exp(β q_i)`` over N candidates drawn around
   the target ``R_max`` (the data's best return) with ``δ = 2·R_max`` — and added to
   the buffer;
3. ``updates_per_episode`` (200) gradient steps of the joint loss on buffer windows;
4. repeat until ``env_steps`` environment steps are spent.

The offline run's normalisation stays fixed (inputs keep the scale the model learnt),
its optimizers continue from their saved state, and the transformer's learning rate
stays where the offline schedule ended. Evaluation (the offline protocol: double check
in alignment mode, fixed seeds) runs before the first episode and every
``eval_every`` environment steps. The output folder is a run folder like an offline
one (``doctor_rl.load`` and ``doctor-rl eval`` read it), plus ``finetune.json``,
``episodes.csv``, ``evaluations.csv`` and ``finetune_summary.json``. Checkpoints carry
the online episodes of the buffer and every RNG: a resumed run continues exactly.
"""

from doctor_rl.finetune.buffer import TrajectoryBuffer, rollout
from doctor_rl.finetune.config import EXPLORE_RULES, Explore, FinetuneConfig
from doctor_rl.finetune.logs import read_csv
from doctor_rl.finetune.tuner import FineTuner, finetune

__all__ = [
    "EXPLORE_RULES",
    "Explore",
    "FineTuner",
    "FinetuneConfig",
    "TrajectoryBuffer",
    "finetune",
    "read_csv",
    "rollout",
]
