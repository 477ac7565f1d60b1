"""An optimizer's state as named tensors plus JSON (and back): how checkpoints store
it without pickling. Used by the trainer's checkpoints and by the behaviour agents."""

from __future__ import annotations

from typing import Any

import torch
from torch.optim import Optimizer


def optimizer_tensors(
    name: str, optimizer: Optimizer
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    state = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for param_id, entries in state["state"].items():
        for key, value in entries.items():
            if torch.is_tensor(value):
                tensors[f"{name}.{param_id}.{key}"] = value.detach().cpu().clone().contiguous()
            else:
                scalars.setdefault(str(param_id), {})[key] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def restore_optimizer(
    name: str, optimizer: Optimizer, tensors: dict[str, torch.Tensor], meta: dict[str, Any]
) -> None:
    state: dict[int, dict[str, Any]] = {}
    prefix = f"{name}."
    for key, value in tensors.items():
        if key.startswith(prefix):
            param_id, entry = key[len(prefix) :].split(".", 1)
            state.setdefault(int(param_id), {})[entry] = value
    for param_id, entries in meta["scalars"].items():
        state.setdefault(int(param_id), {}).update(entries)
    params = [p for group in optimizer.param_groups for p in group["params"]]
    for index, entries in state.items():
        if not 0 <= index < len(params):
            raise ValueError(f"state for parameter {index}, the model has {len(params)}")
        for entry, value in entries.items():
            if torch.is_tensor(value) and value.dim() and value.shape != params[index].shape:
                raise ValueError(
                    f"{name}.{index}.{entry} has shape {tuple(value.shape)}, "
                    f"its parameter {tuple(params[index].shape)}"
                )
    groups = meta["param_groups"]
    for group in groups:
        if "betas" in group:
            group["betas"] = tuple(group["betas"])
    optimizer.load_state_dict({"state": state, "param_groups": groups})
