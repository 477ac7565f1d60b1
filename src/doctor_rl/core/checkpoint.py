"""Checkpoints: safetensors for tensors, JSON for everything else; nothing is pickled.

A run folder holds ``config.json``, ``normalization.json``, ``dataset.json`` and
``checkpoints/step_XXXXXXXX/`` with

- ``weights.safetensors``: ``online.*`` (the model) and ``target.*`` (its EMA copy);
- ``optimizer.safetensors``: every optimizer's tensor state, plus the torch RNG state;
- ``state.json``: step, optimizer hyper-parameters, sampler and mask RNG states;
- ``extra.safetensors`` (fine-tuning only): the online episodes of the replay buffer.

``checkpoints/LATEST`` names the newest complete checkpoint. Each checkpoint is
written under a temporary name and renamed, and LATEST is replaced atomically, so
an interrupted save never leaves a half-written checkpoint in use.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import safetensors
import torch
from safetensors.torch import load_file, save_file
from torch import nn
from torch.optim import Optimizer

from doctor_rl.core.files import DiskFull, disk_full, is_disk_full, write_json, write_text_atomic
from doctor_rl.core.optimizer_state import optimizer_tensors, restore_optimizer
from doctor_rl.core.records import RecordError, read_json_object

LATEST = "LATEST"
_STEP_FOLDER = re.compile(r"step_\d{8}")


def checkpoint_name(step: int) -> str:
    """A checkpoint's name at ``step`` (``step_00001000``): its folder, or for d3rlpy's
    runs its ``.safetensors`` file. The one place the pattern is written (d3rlpy's
    worker, which runs in its own environment without doctor-rl, spells it too)."""
    return f"step_{step:08d}"


def save_checkpoint(
    run_dir: Path,
    step: int,
    online: nn.Module,
    target: nn.Module | None,
    optimizers: Mapping[str, Optimizer],
    state: dict[str, Any],
    extra: dict[str, torch.Tensor] | None = None,
) -> Path:
    """Write checkpoint ``step`` and point LATEST at it; returns its folder.
    ``extra``: more tensors of the run's state (``extra.safetensors``, e.g. a replay
    buffer), written inside the same atomic folder."""
    folder = run_dir / "checkpoints" / checkpoint_name(step)
    tmp = folder.with_name(f".{folder.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    with _removed_if_it_fails(tmp, run_dir, folder):
        tmp.mkdir(parents=True)
        weights = {
            f"online.{k}": v.detach().cpu().clone().contiguous()
            for k, v in online.state_dict().items()
        }
        if target is not None:
            weights.update(
                {
                    f"target.{k}": v.detach().cpu().clone().contiguous()
                    for k, v in target.state_dict().items()
                }
            )
        save_file(weights, str(tmp / "weights.safetensors"))
        saved: dict[str, torch.Tensor] = {"rng.torch": torch.get_rng_state()}
        device = _device_of(online)
        if device.type == "cuda":  # dropout on the GPU draws from the GPU's generator
            saved["rng.cuda"] = torch.cuda.get_rng_state(device)
        optimizer_meta: dict[str, Any] = {}
        for name, optimizer in optimizers.items():
            tensors, meta = optimizer_tensors(name, optimizer)
            saved.update(tensors)
            optimizer_meta[name] = meta
        save_file(saved, str(tmp / "optimizer.safetensors"))
        if extra is not None:
            save_file({k: v.contiguous() for k, v in extra.items()}, str(tmp / "extra.safetensors"))
        write_json(tmp / "state.json", {"step": step, "optimizers": optimizer_meta, **state})
    if folder.exists():
        shutil.rmtree(folder)
    tmp.rename(folder)
    write_text_atomic(run_dir / "checkpoints" / LATEST, folder.name + "\n")
    return folder


@contextmanager
def _removed_if_it_fails(tmp: Path, run_dir: Path, folder: Path) -> Iterator[None]:
    """A save that raises leaves nothing that looks like a checkpoint; a full disk says
    so in one line (:class:`DiskFull`), naming the checkpoint kept."""
    try:
        yield
    except Exception as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if is_disk_full(exc) and not isinstance(exc, DiskFull):
            previous = latest_checkpoint(run_dir)
            kept = f"the last checkpoint, {previous.name}, is kept" if previous else ""
            raise disk_full(exc, f"checkpoint {folder}", kept) from exc
        raise


def latest_checkpoint(run_dir: Path) -> Path | None:
    pointer = run_dir / "checkpoints" / LATEST
    if not pointer.is_file():
        return None
    name = pointer.read_text().strip()
    if not _STEP_FOLDER.fullmatch(name):
        raise RecordError(f"{pointer}: must name a checkpoint folder step_NNNNNNNN, got {name!r}")
    folder = run_dir / "checkpoints" / name
    if not (folder / "state.json").is_file():
        raise FileNotFoundError(f"{pointer} names {folder.name}, which is incomplete or missing")
    return folder


def prune_checkpoints(run_dir: Path, keep: int) -> list[Path]:
    """Delete all but the newest ``keep`` complete checkpoints (0: keep all) — never the
    one LATEST names — and the temporary folders of saves that were interrupted (a run
    folder has one writer: the trainer calls this). Returns what was removed."""
    folder = run_dir / "checkpoints"
    removed = sorted(folder.glob(".step_*.tmp"))
    complete = sorted(p for p in folder.glob("step_*") if (p / "state.json").is_file())
    latest = latest_checkpoint(run_dir)
    if keep > 0:
        removed += [p for p in complete[:-keep] if p != latest]
    for path in removed:
        shutil.rmtree(path)
    return removed


def read_tensors(path: Path) -> dict[str, torch.Tensor]:
    """A safetensors file, or a :class:`RecordError` naming it (zero-byte, truncated,
    random or pickled files are all refused by the safetensors header check: nothing in
    them is executed)."""
    if not path.is_file():
        raise RecordError(f"{path}: missing (a checkpoint needs it)")
    try:
        return load_file(str(path))
    except (safetensors.SafetensorError, OSError) as exc:
        raise RecordError(f"{path}: not a readable safetensors file ({exc})") from None


def check_tensors(
    path: Path, prefix: str, tensors: dict[str, torch.Tensor], module: nn.Module
) -> dict[str, torch.Tensor]:
    """The tensors of ``module`` under ``prefix.`` in a weights file, checked against the
    module before it is touched: the same names, shapes and dtypes, every value finite."""
    wanted = {k[len(prefix) + 1 :]: v for k, v in tensors.items() if k.startswith(prefix + ".")}
    expected = module.state_dict()
    missing = [k for k in expected if k not in wanted]
    if missing:
        more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
        raise RecordError(
            f"{path}: tensor '{prefix}.{missing[0]}'{more} missing (the run's config builds a "
            "model that has it: the weights are from another model or damaged)"
        )
    unexpected = [k for k in wanted if k not in expected]
    if unexpected:
        raise RecordError(
            f"{path}: tensor '{prefix}.{unexpected[0]}' is not part of the model the run's "
            "config builds"
        )
    for key, value in wanted.items():
        want = expected[key]
        if value.shape != want.shape:
            raise RecordError(
                f"{path}: tensor '{prefix}.{key}' has shape {tuple(value.shape)}, the model "
                f"the run's config builds needs {tuple(want.shape)}"
            )
        if value.dtype != want.dtype:
            raise RecordError(
                f"{path}: tensor '{prefix}.{key}' is {value.dtype}, the model needs {want.dtype}"
            )
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise RecordError(f"{path}: tensor '{prefix}.{key}' holds NaN or infinite values")
    return wanted


def _device_of(module: nn.Module) -> torch.device:
    return next(module.parameters()).device


def load_weights(folder: Path, module: nn.Module, prefix: str = "online") -> None:
    path = folder / "weights.safetensors"
    module.load_state_dict(check_tensors(path, prefix, read_tensors(path), module))


def load_checkpoint(
    folder: Path,
    online: nn.Module,
    target: nn.Module | None,
    optimizers: Mapping[str, Optimizer],
) -> dict[str, Any]:
    """Restore weights, optimizers and the torch RNG; return ``state.json``."""
    load_weights(folder, online, "online")
    if target is not None:
        load_weights(folder, target, "target")
    state = read_json_object(folder / "state.json")
    path = folder / "optimizer.safetensors"
    tensors = read_tensors(path)
    try:
        for name, optimizer in optimizers.items():
            restore_optimizer(name, optimizer, tensors, state["optimizers"][name])
        rng = tensors["rng.torch"]
        torch.set_rng_state(rng)
        device = _device_of(online)
        if device.type == "cuda" and "rng.cuda" in tensors:
            torch.cuda.set_rng_state(tensors["rng.cuda"], device)
        if not isinstance(state.get("step"), int) or state["step"] < 0:
            raise ValueError(f"step must be a non-negative integer, got {state.get('step')!r}")
    except KeyError as exc:
        raise RecordError(
            f"{folder}: the optimizer state has no entry {exc.args[0]!r} (damaged checkpoint)"
        ) from None
    except (ValueError, TypeError, RuntimeError) as exc:
        raise RecordError(f"{folder}: the optimizer state does not fit the model ({exc})") from None
    return state
