"""A trained run of any method, loaded from its run folder: ``doctor_rl.load(path)``."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from torch import nn

from doctor_rl.config import TrainConfig
from doctor_rl.core.checkpoint import latest_checkpoint, load_weights
from doctor_rl.core.devices import torch_device
from doctor_rl.core.records import RecordError
from doctor_rl.core.run_folder import check_run_task, read_dataset_record
from doctor_rl.data.normalization import Normalization
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.history import Policy, ReturnConditionedHistory
from doctor_rl.methods import get_method
from doctor_rl.tasks import Task, get_task


class Agent:
    def __init__(
        self,
        run_dir: Path,
        checkpoint: Path,
        config: TrainConfig,
        normalization: Normalization,
        model: nn.Module,
        dataset_record: dict[str, Any],
    ):
        self.run_dir = run_dir
        self.checkpoint = checkpoint
        self.config = config
        self.normalization = normalization
        self.model = model.eval()
        self.dataset_record = dataset_record

    @classmethod
    def load(cls, path: str | Path, device: str = "cpu") -> Agent:
        """``path``: a run folder (its latest checkpoint) or one checkpoint folder."""
        path = Path(path)
        chosen = torch_device(device)
        if (path / "weights.safetensors").is_file():
            checkpoint, run_dir = path, path.parent.parent
        else:
            run_dir = path
            found = latest_checkpoint(run_dir) if (run_dir / "config.json").is_file() else None
            if found is None:
                raise FileNotFoundError(
                    f"{path} is not a doctor-rl run folder (no checkpoint found)"
                )
            checkpoint = found
        config = TrainConfig.load(run_dir / "config.json")
        task = get_task(config.task)
        dataset_record = read_dataset_record(run_dir)
        check_run_task(run_dir, config.task, config.dataset, dataset_record)
        normalization = Normalization.load(run_dir / "normalization.json", task.obs_dim)
        if normalization.return_token_horizon != config.model.token_horizon:
            raise RecordError(
                f"{run_dir / 'normalization.json'}: return_token_horizon is "
                f"{normalization.return_token_horizon!r}, but config.json's model "
                f"(return_token {config.model.return_token!r}) feeds "
                f"{config.model.token_horizon!r}; the two files are not from one run"
            )
        method = get_method(config.method)
        model, _, _ = method.build(config, task.obs_dim, task.act_dim, config.resolved_context())
        load_weights(checkpoint, model)
        model.to(chosen)
        return cls(run_dir, checkpoint, config, normalization, model, dataset_record)

    @property
    def task(self) -> Task:
        return get_task(self.config.task)

    def target_from_score(self, target_score: float) -> float:
        """The return whose normalised score (task reference) is ``target_score``."""
        ref = self.task.reference()
        return ref.min_score + target_score / 100.0 * (ref.max_score - ref.min_score)

    def resolve_target(self, target_return: float | None, target_score: float | None) -> float:
        if (target_return is None) == (target_score is None):
            raise ValueError("give exactly one of target_return and target_score")
        if target_return is not None:
            return self.task.check_target_return(target_return, "target_return")
        target = self.target_from_score(target_score)  # type: ignore[arg-type]
        asked = f"target_score {target_score:g} (a return of {target:g})"
        return self.task.check_target_return(target, asked=asked)

    def batched_policy(
        self,
        target_returns: np.ndarray,
        double_check: DoubleCheckConfig | None = None,
        seed: int = 0,
    ) -> ReturnConditionedHistory:
        """The method's policy for E environments (:meth:`doctor_rl.methods.Method.policy`):
        Doctor's double check; MTM's single return token (the double check with N = 1);
        DT's own evaluation."""
        targets = np.asarray(target_returns, dtype=np.float64)
        return get_method(self.config.method).policy(
            self.model, self.normalization, self.config, targets, double_check, seed
        )

    def policy(
        self,
        target_return: float | None = None,
        *,
        target_score: float | None = None,
        seed: int = 0,
        **double_check: Any,
    ) -> Policy:
        """A single-environment policy of this run's method aiming at ``target_return``
        (return units) or a normalised ``target_score``; keyword arguments set
        :class:`DoubleCheckConfig` fields, for a method with a value head to choose by
        (given to another, they are refused: it would ignore them)."""
        method = get_method(self.config.method)
        if double_check and not method.value_head:
            raise ValueError(
                f"method {method.name!r} has no value head to double-check with, so it does "
                f"not use {', '.join(sorted(double_check))}; ask for the target alone"
            )
        config = replace(DoubleCheckConfig(), **double_check)
        target = self.resolve_target(target_return, target_score)
        return Policy(self.batched_policy(np.array([target]), config, seed))


def load(path: str | Path, device: str = "cpu") -> Agent:
    return Agent.load(path, device)
