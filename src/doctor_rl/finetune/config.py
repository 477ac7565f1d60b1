"""What a fine-tuning run is asked to do (``doctor-rl finetune``'s options)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from doctor_rl.core.records import SEED_MAX, require_int, require_real
from doctor_rl.core.runtime_config import THREADS_MAX
from doctor_rl.doctor.double_check import CANDIDATES_MAX

Explore = Literal["boltzmann", "max", "single"]
EXPLORE_RULES: tuple[Explore, ...] = ("boltzmann", "max", "single")


@dataclass
class FinetuneConfig:
    env_steps: int = 200_000  # environment steps to spend (paper: 200k; Table 4: 20k, 100k)
    updates_per_episode: int = 200  # gradient steps after each episode (paper: 200)
    top_fraction: float = 0.05  # offline episodes that seed the buffer, best first (paper: 5%)
    # boltzmann: Eq. 9 (the paper's explorer); max: argmax q over the same candidates;
    # single: no double check, one candidate at the target (plain fine-tuning)
    explore: Explore = "boltzmann"
    target_return: float | None = None  # exploration target; None: the data's max return
    window_factor: float = 2.0  # δ = factor × target (paper: δ = 2·R_max)
    beta: float = 100.0  # Boltzmann β on the normalised value scale (paper: 100)
    num_candidates: int = 64  # N of the explorer (paper: 300; 64 as at the cpu evaluation)
    batch_size: int | None = None  # windows per update; None: the offline run's
    lr: float | None = None  # transformer rate; None: where the offline schedule ended
    eval_every: int = 20_000  # environment steps between evaluations (and one at 0 and the end)
    eval_episodes: int = 10  # episodes per evaluation, seeded eval_seed + i
    eval_seed: int = 0  # the offline protocol's seeds
    eval_target: float | None = None  # evaluation target; None: the data's max return
    eval_num_candidates: int = 64  # N of the evaluation's double check (alignment mode)
    checkpoint_every: int = 10  # episodes between checkpoints (plus one at every evaluation)
    seed: int = 0  # seeds the episodes' environments, the explorer, windows and masks
    threads: int | None = None  # torch threads; None: torch's default

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def same_run(self, saved: dict[str, Any]) -> bool:
        """Whether ``saved`` (a ``finetune.json`` config) is this run's config; what a
        resume may change (the step budget, the thread count) is left out."""
        free = dict.fromkeys(("env_steps", "threads"))
        return {**saved, **free} == {**self.to_dict(), **free}

    def check(self) -> None:
        """Every field against its range, naming it (the options are checked by the CLI
        first; this is the Python API's and a resumed run's check)."""
        if self.explore not in EXPLORE_RULES:
            raise ValueError(f"explore must be one of {', '.join(EXPLORE_RULES)}: {self.explore!r}")
        require_real("top_fraction", self.top_fraction, 0.0, 1.0, low_open=True)
        for name in ("env_steps", "eval_every", "eval_episodes", "checkpoint_every"):
            require_int(name, getattr(self, name))
        for name in ("num_candidates", "eval_num_candidates"):
            require_int(name, getattr(self, name), 1, CANDIDATES_MAX)
        require_int("updates_per_episode", self.updates_per_episode, 0)
        for name in ("seed", "eval_seed"):
            require_int(name, getattr(self, name), 0, SEED_MAX)
        require_real("window_factor", self.window_factor, 0.0, low_open=True)
        require_real("beta", self.beta, 0.0)
        for name in ("target_return", "eval_target"):
            if getattr(self, name) is not None:
                require_real(name, getattr(self, name))
        if self.batch_size is not None:
            require_int("batch_size", self.batch_size)
        if self.lr is not None:
            require_real("lr", self.lr, 0.0, low_open=True)
        if self.threads is not None:
            require_int("threads", self.threads, 1, THREADS_MAX)
