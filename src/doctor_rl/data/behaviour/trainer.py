"""Training the behaviour agent in resumable chunks of ``checkpoint_every`` steps."""

from __future__ import annotations

import csv
import json
import shutil
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from doctor_rl.core.files import write_json, write_text_atomic
from doctor_rl.data.behaviour.policy import BehaviourPolicy, evaluate_policy_returns
from doctor_rl.data.behaviour.recipe import BehaviourRecipe, behaviour_dir
from doctor_rl.data.behaviour.sb3 import (
    load_episodes,
    load_replay,
    make_train_env,
    model_tensors,
    new_model,
    numpy_state,
    python_state,
    restore_model,
    running_mean_std,
    save_episodes,
    save_replay,
    set_numpy_state,
    set_python_state,
    set_running_mean_std,
)
from doctor_rl.data.dataset import Episode

# ---------------------------------------------------------------------------- training
EVAL_SEED = 10_000  # evaluation episodes never share seeds with training or data


class BehaviourTrainer:
    """Trains (or resumes) one robot's behaviour agent in checkpointed chunks."""

    def __init__(
        self,
        recipe: BehaviourRecipe,
        seed: int = 0,
        folder: Path | None = None,
        *,
        progress: bool = True,
    ):
        recipe.check()
        self.recipe = recipe
        self.seed = seed
        self.folder = folder or behaviour_dir(recipe.robot, seed)
        self.progress = progress

    # ---------------------------------------------------------------- state on disk
    @property
    def checkpoints(self) -> Path:
        return self.folder / "checkpoints"

    def chunk_dir(self, chunk: int) -> Path:
        return self.checkpoints / f"chunk_{chunk:04d}"

    def latest_chunk(self) -> int | None:
        pointer = self.checkpoints / "LATEST"
        if not pointer.is_file():
            return None
        chunk = int(pointer.read_text().strip().removeprefix("chunk_"))
        if not (self.chunk_dir(chunk) / "state.json").is_file():
            raise FileNotFoundError(f"{pointer} names chunk {chunk}, which is incomplete")
        return chunk

    @property
    def finished(self) -> bool:
        latest = self.latest_chunk()
        return latest is not None and latest + 1 >= self.recipe.num_chunks

    def check_folder(self) -> None:
        """The folder's recipe, seed and build mode must be this run's: chunks trained
        with numeric code paths pinned and chunks trained with the CPU's own would make
        one agent of two (a folder from before the modes counts as native)."""
        from doctor_rl.data.portable import current_mode, mode_name

        stored = self.folder / "recipe.json"
        mode = mode_name(current_mode())
        wanted = {"recipe": self.recipe.to_json(), "seed": self.seed}
        if stored.is_file():
            found = json.loads(stored.read_text())
            found_mode = mode_name({"mode": found.pop("build_mode", "native")})
            if found != wanted:
                raise ValueError(
                    f"{self.folder} was trained with another recipe or seed "
                    f"({stored}); delete the folder or pick another seed"
                )
            if found_mode != mode:
                other = "--native" if found_mode == "native" else "without --native"
                raise ValueError(
                    f"{stored}: {self.folder.name} was trained in the {found_mode} build mode "
                    f"and this build runs in the {mode} mode; appending would mix the two in "
                    f"one agent: build {other}, or delete the folder to train afresh"
                )
        else:
            self.folder.mkdir(parents=True, exist_ok=True)
            write_json(stored, {**wanted, "build_mode": mode})

    def _check_versions(self, fresh: bool) -> None:
        """Training more chunks with other physics or learner versions than the folder's
        first chunks were trained with would make one agent (and one dataset) from two
        of them: refused, naming the package. A folder made before versions were kept
        (no ``versions.json``) is not checked."""
        from doctor_rl.data.recorded import installed_versions, packages_for

        stored = self.folder / "versions.json"
        mine = installed_versions(packages_for(f"{self.recipe.robot}-medium"))
        if fresh:
            write_json(stored, mine)
            return
        if not stored.is_file():
            return
        found = json.loads(stored.read_text())
        diff = [
            f"{k} {found.get(k)} there, {v} installed" for k, v in mine.items() if found.get(k) != v
        ]
        if diff:
            raise ValueError(
                f"{stored}: {self.folder.name} was trained with other package versions "
                f"({'; '.join(diff)}); resuming would mix two versions in one agent: install "
                "the folder's versions, or delete the folder to train afresh"
            )

    def evaluations(self) -> list[dict[str, float]]:
        """Every checkpoint's evaluation (read from the checkpoints, in chunk order)."""
        latest = self.latest_chunk()
        rows = []
        for chunk in range(0 if latest is None else latest + 1):
            state = json.loads((self.chunk_dir(chunk) / "state.json").read_text())
            rows.append(state["evaluation"])
        return rows

    # ---------------------------------------------------------------- the loop
    def train(self, until_chunk: int | None = None) -> None:
        """Train up to (and including) chunk ``until_chunk`` (default: all), resuming
        from the latest checkpoint."""
        from doctor_rl.core.devices import torch_threads

        self.check_folder()
        last = self.recipe.num_chunks - 1 if until_chunk is None else until_chunk
        latest = self.latest_chunk()
        start = 0 if latest is None else latest + 1
        if start > last:
            return
        self._check_versions(fresh=latest is None)
        # One thread while the agent trains (its results depend on the thread count); the
        # caller's count is put back after, or a build followed by training in the same
        # process (the main job) trained at one thread on a 2-core machine.
        with torch_threads(1):
            self._train_chunks(start, last)

    def _train_chunks(self, start: int, last: int) -> None:
        env, recorder = make_train_env(self.recipe)
        model = new_model(self.recipe, env, self.seed)
        if start > 0:  # resume from the latest complete chunk
            self._load_into(model, env, start - 1)
        bar = None
        if self.progress:
            from tqdm.auto import tqdm

            bar = tqdm(
                total=self.recipe.num_chunks * self.recipe.checkpoint_every,
                initial=start * self.recipe.checkpoint_every,
                desc=f"behaviour {self.recipe.robot} ({self.recipe.algorithm})",
                unit="step",
                unit_scale=True,
            )
        try:
            for chunk in range(start, last + 1):
                started = time.perf_counter()
                env.seed(self.seed * 1000 + chunk)
                model._last_obs = None  # a fresh reset at every chunk start
                model.learn(total_timesteps=self.recipe.checkpoint_every, reset_num_timesteps=False)
                episodes = recorder.cut()
                returns = self._evaluate(model, env)
                self._save(chunk, model, env, episodes, returns, time.perf_counter() - started)
                if bar is not None:
                    bar.update(self.recipe.checkpoint_every)
                    bar.set_postfix(eval_return=f"{returns.mean():.0f}")
        finally:
            if bar is not None:
                bar.close()
            env.close()

    def _evaluate(self, model: Any, env: Any) -> np.ndarray:
        from stable_baselines3.common.vec_env import VecNormalize

        def act(obs: np.ndarray, deterministic: bool) -> np.ndarray:
            if isinstance(env, VecNormalize):
                obs = np.asarray(env.normalize_obs(obs))
            action, _ = model.predict(obs, deterministic=deterministic)
            return np.asarray(action)

        import torch

        with torch.random.fork_rng():
            torch.manual_seed(EVAL_SEED)
            return evaluate_policy_returns(
                act, self.recipe.env_id, self.recipe.eval_episodes, EVAL_SEED
            )

    def _save(
        self,
        chunk: int,
        model: Any,
        env: Any,
        episodes: list[Episode],
        returns: np.ndarray,
        seconds: float,
    ) -> None:
        from safetensors.torch import save_file
        from stable_baselines3.common.vec_env import VecNormalize

        folder = self.chunk_dir(chunk)
        tmp = folder.with_name(f".{folder.name}.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        tensors, optimizer_meta = model_tensors(model)
        save_file(tensors, str(tmp / "policy.safetensors"))
        vecnorm = None
        if isinstance(env, VecNormalize):
            vecnorm = {
                "obs_rms": running_mean_std(env.obs_rms),
                "ret_rms": running_mean_std(env.ret_rms),
                "clip_obs": float(env.clip_obs),
            }
        evaluation = {
            "chunk": chunk,
            "env_steps": int(model.num_timesteps),
            "return_mean": float(returns.mean()),
            "return_std": float(returns.std()),
            "episodes": len(returns),
            "chunk_seconds": round(seconds, 2),
        }
        state = {
            "chunk": chunk,
            "num_timesteps": int(model.num_timesteps),
            "n_updates": int(getattr(model, "_n_updates", 0)),
            "optimizers": optimizer_meta,
            "vecnormalize": vecnorm,
            "rng_numpy": numpy_state(),
            "rng_python": python_state(),
            "evaluation": evaluation,
            "returns": returns.tolist(),
        }
        save_episodes(tmp / "rollouts.npz", episodes)
        if self.recipe.algorithm == "sac":
            save_replay(tmp / "replay.npz", model.replay_buffer)
        write_json(tmp / "state.json", state)
        if folder.exists():
            shutil.rmtree(folder)
        tmp.rename(folder)
        write_text_atomic(self.checkpoints / "LATEST", folder.name + "\n")
        if chunk > 0:  # only the latest replay buffer is needed to resume
            (self.chunk_dir(chunk - 1) / "replay.npz").unlink(missing_ok=True)
        self._append_csv(evaluation)

    def _append_csv(self, evaluation: Mapping[str, Any]) -> None:
        path = self.folder / "evaluations.csv"
        rows = []
        if path.is_file():
            with path.open() as handle:
                rows = [r for r in csv.DictReader(handle) if int(r["chunk"]) < evaluation["chunk"]]
        rows.append({k: str(v) for k, v in evaluation.items()})
        tmp = path.with_name(path.name + ".tmp")
        with tmp.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(evaluation))
            writer.writeheader()
            writer.writerows(rows)
        tmp.replace(path)

    def _load_into(self, model: Any, env: Any, chunk: int) -> None:
        from safetensors.torch import load_file
        from stable_baselines3.common.vec_env import VecNormalize

        folder = self.chunk_dir(chunk)
        state = json.loads((folder / "state.json").read_text())
        tensors = load_file(str(folder / "policy.safetensors"))
        restore_model(model, tensors, state["optimizers"])
        model.num_timesteps = int(state["num_timesteps"])
        model._n_updates = int(state["n_updates"])
        if isinstance(env, VecNormalize):
            set_running_mean_std(env.obs_rms, state["vecnormalize"]["obs_rms"])
            set_running_mean_std(env.ret_rms, state["vecnormalize"]["ret_rms"])
        if self.recipe.algorithm == "sac":
            load_replay(folder / "replay.npz", model.replay_buffer)
        set_numpy_state(state["rng_numpy"])
        set_python_state(state["rng_python"])

    # ---------------------------------------------------------------- reading back
    def policy(self, chunk: int) -> BehaviourPolicy:
        """The policy saved at ``chunk``, for data collection."""
        from safetensors.torch import load_file

        folder = self.chunk_dir(chunk)
        if not (folder / "state.json").is_file():
            raise FileNotFoundError(f"no behaviour checkpoint {folder}")
        state = json.loads((folder / "state.json").read_text())
        env, _ = make_train_env(self.recipe)
        model = new_model(self.recipe, env, self.seed)
        env.close()
        tensors = load_file(str(folder / "policy.safetensors"))
        policy = {k[len("weights.") :]: v for k, v in tensors.items() if k.startswith("weights.")}
        model.policy.load_state_dict(policy)
        vecnorm = state["vecnormalize"]
        evaluation = state["evaluation"]
        return BehaviourPolicy(
            recipe=self.recipe,
            chunk=chunk,
            timesteps=int(state["num_timesteps"]),
            eval_return_mean=float(evaluation["return_mean"]),
            eval_return_std=float(evaluation["return_std"]),
            folder=folder,
            obs_mean=None if vecnorm is None else np.asarray(vecnorm["obs_rms"]["mean"]),
            obs_var=None if vecnorm is None else np.asarray(vecnorm["obs_rms"]["var"]),
            clip_obs=10.0 if vecnorm is None else float(vecnorm["clip_obs"]),
            _model=model,
        )

    def learner_data(self, until_chunk: int) -> list[Episode]:
        """The episodes the learner collected in chunks ``0 … until_chunk``, in order."""
        episodes: list[Episode] = []
        for chunk in range(until_chunk + 1):
            episodes.extend(load_episodes(self.chunk_dir(chunk) / "rollouts.npz"))
        return episodes

    def choose_medium(self, fraction: float = 1.0 / 3.0) -> tuple[int, int]:
        """(medium chunk, expert chunk) once training is finished.

        The expert is the *best* saved policy by evaluation return (D4RL took its SAC
        agent's final policy; PPO's late policies oscillate here, e.g. Hopper's final
        checkpoint returned 1456 where its best returned 3462, so the final one is not
        an expert). The medium policy is the first checkpoint whose evaluation return
        reaches ``fraction`` of the expert's."""
        evaluations = self.evaluations()
        if len(evaluations) < self.recipe.num_chunks:
            raise RuntimeError(f"{self.folder}: behaviour training is not finished")
        expert = max(evaluations, key=lambda row: row["return_mean"])
        threshold = fraction * expert["return_mean"]
        medium = next(row for row in evaluations if row["return_mean"] >= threshold)
        return int(medium["chunk"]), int(expert["chunk"])
