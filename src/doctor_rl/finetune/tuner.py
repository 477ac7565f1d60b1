"""The fine-tuning loop: roll out, add to the buffer, update, evaluate, checkpoint."""

from __future__ import annotations

import dataclasses
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
from safetensors.torch import load_file

from doctor_rl.agent import Agent
from doctor_rl.core.checkpoint import checkpoint_name, latest_checkpoint, save_checkpoint
from doctor_rl.core.files import truncate_csv, write_json
from doctor_rl.core.provenance import code_version, package_versions
from doctor_rl.core.records import read_json_object, require_keys
from doctor_rl.core.run_guard import run_lock
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.doctor.network import Doctor
from doctor_rl.evaluate import evaluate
from doctor_rl.finetune.buffer import TrajectoryBuffer, episode_seed, rollout
from doctor_rl.finetune.config import FinetuneConfig
from doctor_rl.finetune.logs import EPISODE_FIELDS, EVAL_FIELDS, append_row, read_csv
from doctor_rl.methods import get_method
from doctor_rl.train import Trainer, learning_rate


# ---------------------------------------------------------------------- the loop
class FineTuner:
    def __init__(
        self,
        offline_run: Path | str,
        out: Path | str,
        config: FinetuneConfig,
        dataset: EpisodeDataset | None = None,
        progress: bool = True,
    ):
        """``offline_run``: a trained Doctor run folder (its latest checkpoint) or one of
        its checkpoint folders. ``dataset``: its training data (default: loaded from its
        config; the content hash must match the run's)."""
        config.check()
        self.config = config
        self.out = Path(out)
        self.progress = progress
        self.offline = Agent.load(offline_run)
        offline_config = self.offline.config
        if not get_method(offline_config.method).value_head:
            raise ValueError(
                f"{offline_run} is a {offline_config.method} run: fine-tuning explores with "
                "Doctor's double check and needs its value head (train with --method doctor)"
            )
        if dataset is None:
            from doctor_rl.data.loaders import load

            dataset = load(offline_config.dataset or offline_config.task, task=offline_config.task)
        recorded = self.offline.dataset_record.get("content_hash")
        if recorded and dataset.content_hash() != recorded:
            raise ValueError(
                f"{offline_run} was trained on another dataset than the one given "
                f"(content hash {dataset.content_hash()[:12]} ≠ {recorded[:12]})"
            )
        self.dataset = dataset
        overrides: dict[str, Any] = {
            "runtime": dataclasses.replace(offline_config.runtime, threads=config.threads)
        }
        if config.batch_size is not None:
            overrides["batch_size"] = config.batch_size
        self.train_config = dataclasses.replace(offline_config, **overrides)
        self.lr = (
            config.lr
            if config.lr is not None
            else learning_rate(offline_config, offline_config.steps)
        )
        norm = self.offline.normalization
        self.target = (
            self.offline.task.check_target_return(config.target_return, "--target-return")
            if config.target_return is not None
            else norm.dataset_return_max
        )
        self.eval_target = (
            config.eval_target if config.eval_target is not None else norm.dataset_return_max
        )
        self.buffer = TrajectoryBuffer(dataset, config.top_fraction)
        initial = self.buffer.dataset()
        self.trainer = Trainer(
            self.train_config, self.out, dataset=initial, progress=False, normalization=norm
        )
        self.trainer.load_from(self.offline.checkpoint)
        self.sample_rng = np.random.default_rng([config.seed, 3])
        # gradient updates count from 0 when fine-tuning begins
        self.trainer.continue_at(0, np.random.default_rng([config.seed, 4]))
        self._rebuild_sampler(initial)
        self.env_steps = 0
        self.episodes = 0

    # ------------------------------------------------------------------ pieces
    def _rebuild_sampler(self, dataset: EpisodeDataset | None = None) -> None:
        """Windows from the buffer as it is now (``dataset``: the buffer's, already built)."""
        self.trainer.use_data(
            self.buffer.dataset() if dataset is None else dataset, self.sample_rng
        )

    def explorer(self) -> DoubleCheckConfig:
        c = self.config
        if c.explore == "single":
            return DoubleCheckConfig(num_candidates=1)
        return DoubleCheckConfig(
            num_candidates=c.num_candidates,
            return_window=c.window_factor * abs(self.target),
            mode="boltzmann" if c.explore == "boltzmann" else "max",
            beta=c.beta,
        )

    def agent(self, checkpoint: Path) -> Agent:
        """The live model as an :class:`Agent` (what rollouts and evaluations use)."""
        model = self.trainer.model
        assert isinstance(model, Doctor)
        return Agent(
            self.out,
            checkpoint,
            self.train_config,
            self.offline.normalization,
            model,
            self.offline.dataset_record,
        )

    def _record(self) -> dict[str, Any]:
        return {
            "config": self.config.to_dict(),
            "offline_run": str(self.offline.run_dir),
            "offline_checkpoint": str(self.offline.checkpoint),
            "dataset": {
                k: self.offline.dataset_record.get(k) for k in ("spec", "source", "content_hash")
            },
            "exploration_target": self.target,
            "exploration": self.explorer().to_dict(),
            "evaluation_target": self.eval_target,
            "lr": self.lr,
            "buffer_initial_episodes": self.buffer.initial.num_episodes,
            "buffer_initial_steps": self.buffer.initial.num_steps,
            "buffer_initial_return_min": float(self.buffer.initial.episode_returns().min()),
        }

    def save(self, evaluate_here: bool) -> Path:
        folder = save_checkpoint(
            self.out,
            self.env_steps,
            self.trainer.model,
            self.trainer.target,
            self.trainer.optimizers,
            {
                "env_steps": self.env_steps,
                "episodes": self.episodes,
                "updates": self.trainer.step,
                "evaluate": evaluate_here,
                "sampler_rng": dict(self.sample_rng.bit_generator.state),
                "mask_rng": dict(self.trainer.mask_rng.bit_generator.state),
            },
            extra=self.buffer.online_tensors() or None,
        )
        self._prune(keep=folder)
        return folder

    def _prune(self, keep: Path) -> None:
        """Keep the checkpoints evaluations were made at, and the newest one."""
        for folder in sorted((self.out / "checkpoints").glob("step_*")):
            if folder == keep:
                continue
            state = read_json_object(folder / "state.json")
            if not state.get("evaluate"):
                shutil.rmtree(folder)

    def _prepare(self, resume: bool) -> None:
        existing = latest_checkpoint(self.out)
        if existing is not None and not resume:
            raise FileExistsError(
                f"{self.out} already holds a fine-tuning run (checkpoint {existing.name}); "
                "pass --resume to continue it or choose another --out"
            )
        self.out.mkdir(parents=True, exist_ok=True)
        record = self._record()
        if existing is not None:
            saved = require_keys(
                read_json_object(self.out / "finetune.json"),
                self.out / "finetune.json",
                "offline_checkpoint",
                "config",
            )
            same_offline = saved["offline_checkpoint"] == record["offline_checkpoint"]
            if not (self.config.same_run(saved["config"]) and same_offline):
                raise ValueError(
                    f"{self.out}/finetune.json differs from this run's settings; resume with the "
                    "same offline run and config (only --env-steps and --threads may change)"
                )
            state = self.trainer.load_from(existing)
            extra = existing / "extra.safetensors"
            self.buffer.restore_online(load_file(str(extra)) if extra.exists() else {})
            self.env_steps, self.episodes = int(state["env_steps"]), int(state["episodes"])
            self.sample_rng.bit_generator.state = state["sampler_rng"]
            masks = np.random.default_rng()
            masks.bit_generator.state = state["mask_rng"]
            self.trainer.continue_at(int(state["updates"]), masks)
            self._rebuild_sampler()
            truncate_csv(self.out / "episodes.csv", "env_steps", self.env_steps)
            truncate_csv(self.out / "evaluations.csv", "env_steps", self.env_steps)
        self.train_config.save(self.out / "config.json")
        write_json(self.out / "normalization.json", self.offline.normalization.to_dict())
        write_json(
            self.out / "dataset.json",
            {**self.offline.dataset_record, "finetuned_from": str(self.offline.run_dir)},
        )
        write_json(
            self.out / "finetune.json",
            {**record, "code_version": code_version(), "package_versions": package_versions()},
        )

    def evaluate_now(self, checkpoint: Path) -> dict[str, Any]:
        c = self.config
        check = DoubleCheckConfig(num_candidates=c.eval_num_candidates, mode="alignment")
        result = evaluate(
            self.agent(checkpoint),
            self.eval_target,
            episodes=c.eval_episodes,
            seed=c.eval_seed,
            double_check=check,
        )
        result.save(self.out / "eval" / f"env_{self.env_steps:08d}.json")
        row = {
            "env_steps": self.env_steps,
            "episodes": self.episodes,
            "updates": self.trainer.step,
            "target": round(self.eval_target, 4),
            "return_mean": round(result.mean, 3),
            "return_std": round(result.std, 3),
            "normalized_mean": round(float(result.normalized.mean()), 3),
            "normalized_std": round(float(result.normalized.std()), 3),
            "wall_s": result.payload["wall_s"],
        }
        append_row(self.out / "evaluations.csv", EVAL_FIELDS, row)
        return row

    def _evaluated(self, env_steps: int) -> bool:
        return any(row["env_steps"] == env_steps for row in read_csv(self.out / "evaluations.csv"))

    # ------------------------------------------------------------------ run
    def run(self, resume: bool = False, until_episodes: int | None = None) -> dict[str, Any]:
        """Fine-tune until ``config.env_steps`` are spent (or stop, checkpointed, after
        episode ``until_episodes``); returns the summary (also ``finetune_summary.json``).
        Holds the output folder's writer lock (a second writer is refused, naming this)."""
        with run_lock(self.out, "fine-tunes"):
            return self._run(resume, until_episodes)

    def _run(self, resume: bool, until_episodes: int | None) -> dict[str, Any]:
        self._prepare(resume)
        c = self.config
        started = time.perf_counter()
        latest = latest_checkpoint(self.out)
        if latest is None:
            latest = self.save(evaluate_here=True)  # the offline weights: the "before" score
        state = read_json_object(latest / "state.json")
        if state.get("evaluate") and not self._evaluated(self.env_steps):
            self.evaluate_now(latest)
        bar = self._progress_bar()
        explorer = self.explorer()
        last_eval = self._last_eval()
        try:
            while self.env_steps < c.env_steps and (
                until_episodes is None or self.episodes < until_episodes
            ):
                tick = time.perf_counter()
                episode, q_mean = rollout(
                    self.agent(latest),
                    explorer,
                    self.target,
                    env_seed=episode_seed(c.seed, self.episodes, 0),
                    policy_seed=episode_seed(c.seed, self.episodes, 1),
                )
                rolled = time.perf_counter()
                self.buffer.add(episode)
                self._rebuild_sampler()
                losses: dict[str, list[float]] = {"loss": [], "td": [], "q_mean": []}
                for _ in range(c.updates_per_episode):
                    step = self.trainer.train_step(lr=self.lr)
                    for key in losses:
                        losses[key].append(step[key])
                before = self.env_steps
                self.env_steps += len(episode)
                self.episodes += 1
                now = time.perf_counter()
                append_row(
                    self.out / "episodes.csv",
                    EPISODE_FIELDS,
                    {
                        "episode": self.episodes,
                        "env_steps": self.env_steps,
                        "return": round(episode.total_return, 3),
                        "length": len(episode),
                        "target": round(self.target, 4),
                        "updates": self.trainer.step,
                        **{k: round(float(np.mean(v)), 6) if v else "" for k, v in losses.items()},
                        "explore_q": round(q_mean, 4),
                        "rollout_s": round(rolled - tick, 2),
                        "update_s": round(now - rolled, 2),
                        "wall_s": round(now - started, 2),
                    },
                )
                due = (
                    self.env_steps // c.eval_every > before // c.eval_every
                    or self.env_steps >= c.env_steps
                )
                if due or self.episodes % c.checkpoint_every == 0:
                    latest = self.save(evaluate_here=due)
                if due:
                    last_eval = self.evaluate_now(latest)
                if bar is not None:
                    bar.update(len(episode))
                    bar.set_postfix(
                        episodes=self.episodes,
                        ret=f"{episode.total_return:.1f}",
                        eval=f"{last_eval['return_mean']:.1f}" if last_eval else "–",
                    )
            if latest.name != checkpoint_name(self.env_steps):
                latest = self.save(evaluate_here=False)
        finally:
            if bar is not None:
                bar.close()
        summary = self.summary(time.perf_counter() - started)
        write_json(self.out / "finetune_summary.json", summary)
        return summary

    def _last_eval(self) -> dict[str, Any] | None:
        rows = read_csv(self.out / "evaluations.csv")
        return rows[-1] if rows else None

    def summary(self, wall: float) -> dict[str, Any]:
        evaluations = read_csv(self.out / "evaluations.csv")
        episodes = read_csv(self.out / "episodes.csv")
        return {
            "env_steps": self.env_steps,
            "episodes": self.episodes,
            "updates": self.trainer.step,
            "wall_s_this_call": round(wall, 1),
            "before": evaluations[0] if evaluations else None,
            "after": evaluations[-1] if evaluations else None,
            "evaluations": evaluations,
            "episode_returns": [float(row["return"]) for row in episodes],
            "checkpoint": str(latest_checkpoint(self.out)),
            **self._record(),
            "code_version": code_version(),
        }

    def _progress_bar(self) -> Any:
        if not self.progress:
            return None
        from tqdm.auto import tqdm

        return tqdm(
            total=self.config.env_steps, initial=self.env_steps, desc="finetune", unit="step"
        )


def finetune(
    offline_run: Path | str,
    out: Path | str,
    config: FinetuneConfig | None = None,
    *,
    dataset: EpisodeDataset | None = None,
    resume: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Fine-tune a trained Doctor online (see the module docstring); the Python API of
    ``doctor-rl finetune``."""
    tuner = FineTuner(offline_run, out, config or FinetuneConfig(), dataset, progress)
    return tuner.run(resume=resume)
