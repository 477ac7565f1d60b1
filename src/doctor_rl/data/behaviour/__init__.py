"""Behaviour policies for the D4RL-style locomotion datasets, trained by Stable-Baselines3.

D4RL trained one online agent per robot and kept its checkpoints: *medium* data comes
from the first policy at about a third of the expert's return, *medium-replay* is what
the learner collected until then, *expert* comes from the final policy (here: the best
saved one, see :meth:`BehaviourTrainer.choose_medium`). This module
trains that agent with Stable-Baselines3 (PPO or SAC; hyper-parameters in
:data:`BEHAVIOUR_RECIPES`, one visible place per robot) and keeps, for every
checkpoint, the policy, its evaluation return and the transitions the learner
collected since the previous checkpoint.

Training runs in *chunks* of ``checkpoint_every`` environment steps. Each chunk starts
from freshly reset, freshly seeded environments (seed ``seed · 1000 + chunk``), and
the episodes still running when a chunk ends are stored as truncated. Because of that,
a chunk depends only on the state saved at the previous checkpoint, and a build that
was interrupted and resumed gives the same policies and the same data as one that was
not (bit for bit on CPU; a test checks it).

Checkpoints hold tensors in safetensors and everything else in JSON (nothing is
pickled, and Stable-Baselines3's own zip format is not used)::

    <Minari root>/doctor-rl-behaviour/<robot>-seed<seed>/
        recipe.json                  the recipe and seed this folder was trained with
        versions.json                the data-changing package versions it was trained with
        evaluations.csv              chunk, env steps, evaluation return mean / std, wall time
        checkpoints/LATEST
        checkpoints/chunk_0007/
            policy.safetensors       policy (+ optimizer) tensors, torch RNG
            state.json               step counters, VecNormalize statistics, numpy/python RNG
            rollouts.npz             the learner's transitions of this chunk (raw observations)
            replay.npz               SAC only, latest checkpoint only: the replay buffer
"""

from doctor_rl.data.behaviour.policy import BehaviourPolicy, evaluate_policy_returns
from doctor_rl.data.behaviour.recipe import (
    BEHAVIOUR_RECIPES,
    ROBOTS,
    TRAIN_STEPS_PER_SECOND,
    Algorithm,
    BehaviourRecipe,
    behaviour_dir,
    behaviour_root,
)
from doctor_rl.data.behaviour.sb3 import StepBuffer, episode_from_steps, new_step_buffer
from doctor_rl.data.behaviour.trainer import EVAL_SEED, BehaviourTrainer

__all__ = [
    "BEHAVIOUR_RECIPES",
    "EVAL_SEED",
    "ROBOTS",
    "TRAIN_STEPS_PER_SECOND",
    "Algorithm",
    "BehaviourPolicy",
    "BehaviourRecipe",
    "BehaviourTrainer",
    "StepBuffer",
    "behaviour_dir",
    "behaviour_root",
    "episode_from_steps",
    "evaluate_policy_returns",
    "new_step_buffer",
]
