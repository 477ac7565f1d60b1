"""Offline training of any registered method (Doctor: paper Eq. 6, D.1–D.2).

``Trainer(config, run_dir).train()`` samples windows (and masks, for a masked method),
minimises the method's loss with its optimizers, logs to ``metrics.csv`` (and
TensorBoard if asked), checkpoints every ``checkpoint_every`` steps and at the end,
and resumes bit-identically on CPU."""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from doctor_rl.config import TrainConfig, config_differences
from doctor_rl.core.checkpoint import (
    latest_checkpoint,
    load_checkpoint,
    prune_checkpoints,
    save_checkpoint,
)
from doctor_rl.core.devices import torch_device
from doctor_rl.core.files import truncate_csv, write_json
from doctor_rl.core.provenance import code_version, package_versions
from doctor_rl.core.records import RecordError
from doctor_rl.core.run_folder import dataset_record, read_dataset_record
from doctor_rl.core.run_guard import StopSignals, TrainingInterrupted, run_lock
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.normalization import Normalization
from doctor_rl.data.sampler import Batch, WindowSampler
from doctor_rl.doctor.model import sample_training_mask
from doctor_rl.methods import get_method
from doctor_rl.methods.base import StepInputs

METRICS = ("loss",)  # what every method logs; each adds its own (Method.metrics)


def learning_rate(config: TrainConfig, step: int) -> float:
    """Linear warmup to ``lr``, then cosine decay to ``lr_floor · lr`` at the last step."""
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    span = max(config.steps - config.warmup_steps, 1)
    progress = min((step - config.warmup_steps) / span, 1.0)
    floor = config.lr_floor
    return config.lr * (floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * progress)))


def batch_to_tensors(
    batch: dict[str, np.ndarray], norm: Normalization, device: torch.device | str = "cpu"
) -> dict[str, torch.Tensor]:
    # To a GPU from page-locked memory: the copy runs asynchronously (from pageable
    # memory it is staged and synchronous). On the CPU the arrays are used in place.
    pinned = torch.device(device).type == "cuda"
    token = norm.token

    def tensor(key: str) -> torch.Tensor:
        host = torch.from_numpy(batch[key])
        return (host.pin_memory() if pinned else host).to(device, non_blocking=True)

    def steps(prefix: str) -> dict[str, torch.Tensor]:
        """The model's inputs of the window (``prefix`` "") or of the window shifted by
        n steps ("next_", data.sampler: the TD bootstrap's), zeroed where not valid."""
        mask = tensor(f"{prefix}mask")
        return {
            f"{prefix}states": norm.states(tensor(f"{prefix}observations")) * mask.unsqueeze(-1),
            f"{prefix}actions": tensor(f"{prefix}actions"),
            f"{prefix}returns_to_go": token.scaled(tensor(f"{prefix}returns_to_go")),
            f"{prefix}timesteps": tensor(f"{prefix}timesteps"),
            f"{prefix}mask": mask,
        }

    tensors = steps("") | {
        "rewards": token.scaled(tensor("rewards")),
        "terminations": tensor("terminations"),
        "episode_ends": tensor("episode_ends"),
    }
    if "next_mask" in batch:
        tensors |= steps("next_") | {
            "ahead_rewards": token.scaled(tensor("ahead_rewards")),
            "ahead_terminations": tensor("ahead_terminations"),
            "ahead_episode_ends": tensor("ahead_episode_ends"),
        }
    return tensors


class Trainer:
    def __init__(
        self,
        config: TrainConfig,
        run_dir: Path | str,
        dataset: EpisodeDataset | None = None,
        progress: bool = True,
        normalization: Normalization | None = None,
    ):
        """``normalization``: use these statistics instead of the dataset's (fine-tuning
        keeps the offline run's, so the model sees its inputs on the scale it learnt)."""
        self.config = config
        self.run_dir = Path(run_dir)
        self.progress = progress
        if config.runtime.threads is not None:
            torch.set_num_threads(config.runtime.threads)
        # A device this machine lacks is refused before any data is looked for or built.
        self.device = torch_device(config.runtime.device, "config.runtime.device")
        if dataset is None:
            from doctor_rl.data.loaders import load

            dataset = load(config.dataset or config.task, task=config.task)
        self.dataset = dataset
        self.context = config.resolved_context()
        self.normalization = normalization or Normalization.from_dataset(
            dataset, config.discount, config.state_std_floor, config.model.token_horizon
        )
        torch.manual_seed(config.seed)
        self.sampler = WindowSampler(
            dataset,
            self.context,
            seed=config.seed,
            return_discount=config.discount,
            lookahead=config.experimental.td_steps,
        )
        self.mask_rng = np.random.default_rng([config.seed, 1])
        self.method = get_method(config.method)
        self.method.check_config(config)
        self.method.check_data(config, dataset)
        self.model, self.target, self.optimizers = self.method.build(
            config, dataset.obs_dim, dataset.act_dim, self.context
        )
        self.model.to(self.device)
        if self.target is not None:
            self.target.to(self.device)
        self.step = 0
        # What an interrupted run tells its user (the experiments resume by running again).
        self.resume_hint = f"doctor-rl train --resume --out {self.run_dir}"

    # ------------------------------------------------------------------ run folder
    def _dataset_record(self) -> dict[str, Any]:
        return dataset_record(self.dataset, self.config.dataset or self.config.task)

    def _prepare_run_dir(self, resume: bool) -> None:
        existing = latest_checkpoint(self.run_dir)
        if existing is not None and not resume:
            raise FileExistsError(
                f"{self.run_dir} already holds a run (checkpoint {existing.name}); "
                "pass --resume to continue it or choose another --out"
            )
        self.run_dir.mkdir(parents=True, exist_ok=True)
        dataset_record = self._dataset_record()
        if existing is not None:
            saved = TrainConfig.load(self.run_dir / "config.json")
            # What a resume may change: the budget and how the run is executed / logged.
            differ = config_differences(saved, self.config, there="in the run")
            if differ:
                raise ValueError(
                    f"{self.run_dir}/config.json differs from this run's config ({differ}); "
                    "resume with the same config (only --steps and the thread count may change)"
                )
            recorded = read_dataset_record(self.run_dir)["content_hash"]
            if dataset_record["content_hash"] != recorded:
                raise ValueError(
                    f"{self.run_dir} was trained on another dataset (content hash differs)"
                )
            state = load_checkpoint(existing, self.model, self.target, self.optimizers)
            self.step = int(state["step"])
            try:
                self.sampler.load_state_dict(state["sampler_rng"])
                self.mask_rng.bit_generator.state = state["mask_rng"]
            except (KeyError, TypeError, ValueError) as exc:
                raise RecordError(
                    f"{existing}/state.json: the sampler or mask RNG state is damaged ({exc!r})"
                ) from None
            self._truncate_metrics(self.step)
        self.config.save(self.run_dir / "config.json")
        write_json(self.run_dir / "normalization.json", self.normalization.to_dict())
        write_json(
            self.run_dir / "dataset.json",
            {
                **dataset_record,
                "code_version": code_version(),
                "package_versions": package_versions(),
            },
        )

    def _truncate_metrics(self, step: int) -> None:
        truncate_csv(self.run_dir / "metrics.csv", "step", step)

    def save(self) -> Path:
        folder = save_checkpoint(
            self.run_dir,
            self.step,
            self.model,
            self.target,
            self.optimizers,
            {
                "sampler_rng": self.sampler.state_dict(),
                "mask_rng": dict(self.mask_rng.bit_generator.state),
            },
        )
        prune_checkpoints(self.run_dir, self.config.runtime.keep_checkpoints)
        return folder

    # ------------------------------------------------------------------ for fine-tuning
    def load_from(self, checkpoint: Path) -> dict[str, Any]:
        """Weights, optimizers and torch RNG of ``checkpoint`` (a run of this model, e.g.
        the offline run being fine-tuned); returns its ``state.json``."""
        return load_checkpoint(checkpoint, self.model, self.target, self.optimizers)

    def continue_at(self, step: int, mask_rng: np.random.Generator) -> None:
        """Count gradient steps from ``step`` and draw the masks with ``mask_rng``."""
        self.step, self.mask_rng = step, mask_rng

    def use_data(self, dataset: EpisodeDataset, rng: np.random.Generator) -> None:
        """Train on windows of ``dataset`` from now on, drawn with ``rng`` (fine-tuning's
        buffer grows after every episode)."""
        self.dataset = dataset
        self.sampler = WindowSampler(
            dataset,
            self.context,
            seed=0,
            return_discount=self.config.discount,
            rng=rng,
            lookahead=self.config.experimental.td_steps,
        )

    # ------------------------------------------------------------------ one step
    def draw(self) -> tuple[Batch, np.ndarray | None]:
        """The next step's windows and visible tokens (None: a method without masks); a
        fresh trainer's n calls are steps 1…n."""
        c, rng, k = self.config, self.mask_rng, self.context
        mask = (
            sample_training_mask(rng, k, c.mask_ratios, c.mask_mode_weights)
            if self.method.masked
            else None
        )
        return self.sampler.sample(c.batch_size), mask

    def train_step(self, lr: float | None = None) -> dict[str, float]:
        """One gradient step; ``lr``: the transformer's rate (default: the schedule's)."""
        config = self.config
        lr = learning_rate(config, self.step) if lr is None else lr
        for group in self.optimizers[self.method.scheduled].param_groups:
            group["lr"] = lr
        windows, mask = self.draw()
        batch = batch_to_tensors(windows, self.normalization, self.device)
        visible = None if mask is None else torch.from_numpy(mask).to(self.device)
        self.model.train()
        inputs = StepInputs(self.normalization, visible)
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=config.runtime.bf16):
            losses = self.method.loss(self.model, self.target, batch, config, inputs)
        for optimizer in self.optimizers.values():
            optimizer.zero_grad(set_to_none=True)
        logged = self.method.backward(losses, self.model)
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), config.grad_clip, foreach=True)
        for optimizer in self.optimizers.values():
            optimizer.step()
        self.method.after_step(self.model, self.target, config)
        self.step += 1
        scalars = {key: float(value.detach()) for key, value in losses.items()}
        return scalars | logged | {"lr": lr}

    # ------------------------------------------------------------------ loop
    def train(self, resume: bool = False, until: int | None = None) -> dict[str, Any]:
        """Train to ``config.steps`` (or stop early at step ``until``, checkpointed),
        holding the run folder's writer lock (a second writer is refused, naming this
        one). SIGINT / SIGTERM: the current step ends, is checkpointed, and
        :class:`TrainingInterrupted` says how to resume (bit-identical to not stopping)."""
        with run_lock(self.run_dir), StopSignals() as signals:
            return self._train(resume, until, signals)

    def _train(self, resume: bool, until: int | None, signals: StopSignals) -> dict[str, Any]:
        self._prepare_run_dir(resume)
        config = self.config
        stop = config.steps if until is None else min(until, config.steps)
        metrics_path = self.run_dir / "metrics.csv"
        new_file = not metrics_path.exists() or metrics_path.stat().st_size == 0
        logged = (*METRICS, *self.method.metrics)
        columns = ["step", *logged, "lr", "steps_per_s", "wall_s"]
        if not new_file:  # a resumed run keeps its file's columns (older runs logged more)
            with metrics_path.open(newline="") as f:
                columns = next(csv.reader(f))
        writer_file = metrics_path.open("a", newline="")
        writer = csv.DictWriter(writer_file, fieldnames=columns, restval=0.0, extrasaction="ignore")
        if new_file:
            writer.writeheader()
        board = self._tensorboard()
        bar = self._progress_bar()
        started = time.perf_counter()
        window_start, window_steps = started, 0
        last: dict[str, float] = {}
        try:
            while self.step < stop:
                last = self.train_step()
                window_steps += 1
                if self.step % config.runtime.log_every == 0 or self.step == stop:
                    now = time.perf_counter()
                    rate = window_steps / max(now - window_start, 1e-9)
                    window_start, window_steps = now, 0
                    row = {"step": self.step, **{k: round(last[k], 6) for k in logged}}
                    row |= {
                        "lr": last["lr"],
                        "steps_per_s": round(rate, 3),
                        "wall_s": round(now - started, 2),
                    }
                    writer.writerow(row)
                    writer_file.flush()
                    if board is not None:
                        for key in logged:
                            board.add_scalar(f"train/{key}", last[key], self.step)
                    if bar is not None:
                        shown = {k: f"{last[k]:.4f}" for k in ("loss", "td") if k in last}
                        bar.set_postfix(**shown, sps=f"{rate:.1f}")
                if bar is not None:
                    bar.update(1)
                if self.step % config.runtime.checkpoint_every == 0 and self.step < stop:
                    self.save()
                if signals.received is not None and self.step < stop:
                    self.save()
                    raise TrainingInterrupted(
                        signals.received, self.step, self.run_dir, self.resume_hint
                    )
            folder = self.save()
        finally:
            writer_file.close()
            if bar is not None:
                bar.close()
            if board is not None:
                board.close()
        summary = {
            "steps": self.step,
            "wall_s": round(time.perf_counter() - started, 2),
            "checkpoint": str(folder.relative_to(self.run_dir)),
            "final": last,
            "value_check": self.value_check(),
        }
        write_json(self.run_dir / "train_summary.json", summary)
        return summary

    def value_check(self, windows: int = 2048) -> dict[str, float]:
        """The method's diagnostics (:meth:`Method.diagnostics`; Doctor: the value check)
        on ``windows`` windows drawn by a sampler of their own (the training sampler's RNG
        is not touched, so resume stays exact); drawn only if the method looks at them."""

        def held_out() -> dict[str, torch.Tensor]:
            sampler = WindowSampler(
                self.dataset,
                self.context,
                seed=10_000 + self.config.seed,
                return_discount=self.config.discount,
            )
            self.model.eval()
            return batch_to_tensors(sampler.sample(windows), self.normalization, self.device)

        return self.method.diagnostics(self.model, held_out, self.normalization)

    def _progress_bar(self) -> Any:
        if not self.progress:
            return None
        from tqdm.auto import tqdm

        return tqdm(total=self.config.steps, initial=self.step, desc="train", unit="step")

    def _tensorboard(self) -> Any:
        if not self.config.runtime.tensorboard:
            return None
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as exc:
            raise ImportError("TensorBoard logs need `pip install doctor-rl[tensorboard]`") from exc
        return SummaryWriter(str(self.run_dir / "tensorboard"))


def train_or_reuse(
    config: TrainConfig,
    run_dir: Path,
    dataset: EpisodeDataset | None = None,
    progress: bool = True,
) -> float:
    """Train ``run_dir`` to ``config.steps``: nothing if it is there already, a resume if
    it stopped on the way. ``dataset``: None loads the config's. Returns the seconds spent."""
    existing = latest_checkpoint(run_dir)
    if existing is not None and int(existing.name.split("_")[1]) >= config.steps:
        # Reused only if it is the run asked for (a resume checks this in the Trainer).
        differ = config_differences(TrainConfig.load(run_dir / "config.json"), config)
        if differ:
            raise ValueError(
                f"{run_dir} holds a run trained with another config ({differ}); "
                "remove it or choose another output folder"
            )
        return 0.0
    started = time.perf_counter()
    trainer = Trainer(config, run_dir, dataset=dataset, progress=progress)
    trainer.resume_hint = "the same command again (it resumes every unfinished run)"
    trainer.train(resume=existing is not None)
    return time.perf_counter() - started
