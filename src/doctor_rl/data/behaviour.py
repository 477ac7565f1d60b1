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

from __future__ import annotations

import csv
import json
import random
import shutil
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from doctor_rl.data.dataset import Episode, EpisodeDataset
from doctor_rl.files import write_json, write_text_atomic

Algorithm = Literal["ppo", "sac"]
ROBOTS = ("hopper", "walker2d", "halfcheetah")


@dataclass(frozen=True)
class BehaviourRecipe:
    """How one robot's behaviour agent is trained (Stable-Baselines3 arguments)."""

    robot: str
    env_id: str
    algorithm: Algorithm
    total_timesteps: int  # rounded up to whole chunks
    checkpoint_every: int  # env steps per chunk; PPO: a multiple of n_steps · n_envs
    n_envs: int
    normalize: bool  # VecNormalize (observations and rewards) during training
    net_arch: tuple[int, ...]
    hyperparameters: Mapping[str, Any] = field(default_factory=dict)
    policy_kwargs: Mapping[str, Any] = field(default_factory=dict)
    eval_episodes: int = 10
    source: str = ""

    @property
    def num_chunks(self) -> int:
        return -(-self.total_timesteps // self.checkpoint_every)

    def with_budget(
        self, total_timesteps: int | None = None, checkpoint_every: int | None = None
    ) -> BehaviourRecipe:
        """The same recipe with a smaller (or larger) budget, for quick runs and tests."""
        from dataclasses import replace

        every = checkpoint_every or self.checkpoint_every
        if total_timesteps is not None and checkpoint_every is None:
            every = min(every, total_timesteps)
        recipe = replace(
            self, total_timesteps=total_timesteps or self.total_timesteps, checkpoint_every=every
        )
        recipe.check()
        return recipe

    def check(self) -> None:
        if self.algorithm == "ppo":
            rollout = int(self.hyperparameters["n_steps"]) * self.n_envs
            if self.checkpoint_every % rollout:
                raise ValueError(
                    f"{self.robot}: checkpoint_every ({self.checkpoint_every}) must be a "
                    f"multiple of PPO's rollout size n_steps · n_envs = {rollout}"
                )
        elif self.checkpoint_every < int(self.hyperparameters.get("learning_starts", 0)):
            raise ValueError(
                f"{self.robot}: checkpoint_every must be at least SAC's learning_starts"
            )

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["net_arch"] = list(self.net_arch)
        data["hyperparameters"] = dict(self.hyperparameters)
        data["policy_kwargs"] = dict(self.policy_kwargs)
        return data


_PPO = {
    # Stable-Baselines3's PPO defaults, with the 2048-step rollout spread over 8 envs.
    "n_steps": 256,
    "batch_size": 64,
    "n_epochs": 10,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "ent_coef": 0.0,
    "vf_coef": 0.5,
    "max_grad_norm": 0.5,
}
_PPO_SOURCE = (
    "Stable-Baselines3 PPO defaults (its MuJoCo benchmark settings) with 8 envs × 256 steps "
    "per rollout, 64×64 tanh nets and VecNormalize, as measured on the project machine "
    "(DATA.md: PPO, 8 envs, 64×64, reaches Hopper ≈1500 in ~3 min, ≈3300 in ~12 min)"
)

# One visible place for the behaviour agents' hyper-parameters.
BEHAVIOUR_RECIPES: dict[str, BehaviourRecipe] = {
    "hopper": BehaviourRecipe(
        robot="hopper",
        env_id="Hopper-v5",
        algorithm="ppo",
        total_timesteps=2_048_000,
        checkpoint_every=40_960,
        n_envs=8,
        normalize=True,
        net_arch=(64, 64),
        hyperparameters=_PPO,
        source=_PPO_SOURCE,
    ),
    "walker2d": BehaviourRecipe(
        robot="walker2d",
        env_id="Walker2d-v5",
        algorithm="ppo",
        total_timesteps=3_072_000,
        checkpoint_every=40_960,
        n_envs=8,
        normalize=True,
        net_arch=(64, 64),
        hyperparameters=_PPO,
        source=_PPO_SOURCE,
    ),
    "halfcheetah": BehaviourRecipe(
        robot="halfcheetah",
        env_id="HalfCheetah-v5",
        algorithm="sac",
        total_timesteps=1_000_000,
        checkpoint_every=25_000,
        n_envs=1,
        normalize=False,
        net_arch=(128, 128),
        hyperparameters={
            # rl-baselines3-zoo's HalfCheetah SAC settings, with 128×128 nets (CPU budget).
            "learning_starts": 10_000,
            "buffer_size": 1_000_000,
            "batch_size": 256,
            "learning_rate": 3e-4,
            "gamma": 0.99,
            "tau": 0.005,
            "train_freq": 1,
            "gradient_steps": 1,
        },
        source=(
            "rl-baselines3-zoo hyperparams/sac.yml (HalfCheetah) with 128×128 nets instead of "
            "256×256: PPO is weak on HalfCheetah, and 256×256 SAC runs at ~80 steps/s here"
        ),
    ),
}

# Measured on the 2-core project machine (DATA.md and docs/datasets.md), for the
# wall-time estimate printed before a build.
TRAIN_STEPS_PER_SECOND: dict[Algorithm, float] = {"ppo": 2500.0, "sac": 150.0}


def behaviour_root() -> Path:
    from doctor_rl.data.minari_io import datasets_root

    return datasets_root().parent / "doctor-rl-behaviour"


def behaviour_dir(robot: str, seed: int, root: Path | None = None) -> Path:
    return (root or behaviour_root()) / f"{robot}-seed{seed}"


# ---------------------------------------------------------------------------- episodes
StepBuffer = dict[str, list[Any]]


def new_step_buffer() -> StepBuffer:
    """The steps of one running episode: observations, actions, rewards."""
    return {"obs": [], "act": [], "rew": []}


def episode_from_steps(buffer: StepBuffer, final_obs: np.ndarray, *, terminated: bool) -> Episode:
    """An :class:`Episode` from a step buffer; its last step ends it (terminated, or else
    truncated)."""
    n = len(buffer["rew"])
    terminations = np.zeros(n, dtype=np.bool_)
    truncations = np.zeros(n, dtype=np.bool_)
    (terminations if terminated else truncations)[-1] = True
    return Episode(
        observations=np.stack(buffer["obs"]).astype(np.float32),
        actions=np.stack(buffer["act"]).astype(np.float32),
        rewards=np.asarray(buffer["rew"], dtype=np.float32),
        terminations=terminations,
        truncations=truncations,
        final_observation=np.asarray(final_obs, dtype=np.float32),
    )


# ---------------------------------------------------------------------------- envs
def _make_train_env(recipe: BehaviourRecipe) -> Any:
    """DummyVecEnv → TransitionRecorder → (VecNormalize): the recorder sees raw data."""
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    def factory() -> Any:
        return Monitor(gym.make(recipe.env_id))

    recorder = _recorder_class()(DummyVecEnv([factory] * recipe.n_envs))
    if recipe.normalize:
        gamma = float(recipe.hyperparameters.get("gamma", 0.99))
        return VecNormalize(recorder, gamma=gamma), recorder
    return recorder, recorder


_RECORDER: type | None = None


def _recorder_class() -> type:
    """The recorder class (built on first use: Stable-Baselines3 is an optional extra)."""
    global _RECORDER
    if _RECORDER is not None:
        return _RECORDER
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class TransitionRecorder(VecEnvWrapper):
        """A VecEnv wrapper that keeps every transition the learner collects, per episode.

        It sits below VecNormalize, so it stores raw observations and the (clipped) actions
        the environments really received."""

        def __init__(self, venv: Any):
            super().__init__(venv)
            self._running: list[StepBuffer] = []
            self._last_obs: np.ndarray | None = None
            self._actions: np.ndarray | None = None
            self.finished: list[Episode] = []

        def reset(self) -> Any:
            obs = self.venv.reset()
            self._running = [new_step_buffer() for _ in range(self.num_envs)]
            self._last_obs = np.asarray(obs, dtype=np.float32).copy()
            return obs

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = np.asarray(actions, dtype=np.float32).copy()
            self.venv.step_async(actions)

        def step_wait(self) -> Any:
            obs, rewards, dones, infos = self.venv.step_wait()
            assert self._last_obs is not None and self._actions is not None
            for i in range(self.num_envs):
                buffer = self._running[i]
                buffer["obs"].append(self._last_obs[i])
                buffer["act"].append(self._actions[i])
                buffer["rew"].append(float(rewards[i]))
                if dones[i]:
                    truncated = bool(infos[i].get("TimeLimit.truncated", False))
                    final = np.asarray(infos[i]["terminal_observation"], dtype=np.float32)
                    self._finish(i, final, terminated=not truncated)
            self._last_obs = np.asarray(obs, dtype=np.float32).copy()
            return obs, rewards, dones, infos

        def _finish(self, index: int, final_obs: np.ndarray, *, terminated: bool) -> None:
            buffer = self._running[index]
            if buffer["rew"]:
                self.finished.append(episode_from_steps(buffer, final_obs, terminated=terminated))
            self._running[index] = new_step_buffer()

        def cut(self) -> list[Episode]:
            """End the chunk: running episodes become truncated; return the chunk's episodes."""
            assert self._last_obs is not None
            for i in range(self.num_envs):
                self._finish(i, self._last_obs[i], terminated=False)
            episodes, self.finished = self.finished, []
            return episodes

    _RECORDER = TransitionRecorder
    return TransitionRecorder


# ---------------------------------------------------------------------------- model
def _new_model(recipe: BehaviourRecipe, env: Any, seed: int) -> Any:
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.logger import Logger

    policy_kwargs: dict[str, Any] = {"net_arch": list(recipe.net_arch), **recipe.policy_kwargs}
    if recipe.algorithm == "ppo":
        policy_kwargs.setdefault("activation_fn", torch.nn.Tanh)
    algorithm = PPO if recipe.algorithm == "ppo" else SAC
    model: Any = algorithm(
        "MlpPolicy",
        env,
        seed=seed,
        device="cpu",
        verbose=0,
        policy_kwargs=policy_kwargs,
        **dict(recipe.hyperparameters),
    )
    # A logger with no outputs: otherwise every learn() call makes an empty /tmp/SB3-* folder.
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def _model_tensors(model: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """Every tensor a resume needs (policy, optimizers, SAC's entropy coefficient)."""
    import torch

    from doctor_rl.optimizer_state import optimizer_tensors

    tensors: dict[str, torch.Tensor] = {
        f"weights.{k}": v.detach().cpu().clone().contiguous()
        for k, v in model.policy.state_dict().items()
    }
    meta: dict[str, Any] = {}
    optimizers = _optimizers(model)
    for name, optimizer in optimizers.items():
        opt_tensors, opt_meta = optimizer_tensors(name, optimizer)
        tensors.update(opt_tensors)
        meta[name] = opt_meta
    if getattr(model, "log_ent_coef", None) is not None:
        tensors["log_ent_coef"] = model.log_ent_coef.detach().cpu().clone()
    tensors["rng.torch"] = torch.get_rng_state()
    return tensors, meta


def _optimizers(model: Any) -> dict[str, Any]:
    if hasattr(model.policy, "actor") and hasattr(model.policy, "critic"):
        optimizers = {
            "actor": model.policy.actor.optimizer,
            "critic": model.policy.critic.optimizer,
        }
        if getattr(model, "ent_coef_optimizer", None) is not None:
            optimizers["ent_coef"] = model.ent_coef_optimizer
        return optimizers
    return {"policy": model.policy.optimizer}


def _restore_model(model: Any, tensors: Mapping[str, Any], meta: Mapping[str, Any]) -> None:
    import torch

    from doctor_rl.optimizer_state import restore_optimizer

    policy = {k[len("weights.") :]: v for k, v in tensors.items() if k.startswith("weights.")}
    model.policy.load_state_dict(policy)
    if "log_ent_coef" in tensors:
        with torch.no_grad():
            model.log_ent_coef.copy_(tensors["log_ent_coef"])
    for name, optimizer in _optimizers(model).items():
        restore_optimizer(name, optimizer, dict(tensors), meta[name])
    torch.set_rng_state(tensors["rng.torch"])


def _running_mean_std(rms: Any) -> dict[str, Any]:
    return {"mean": rms.mean.tolist(), "var": rms.var.tolist(), "count": float(rms.count)}


def _set_running_mean_std(rms: Any, data: Mapping[str, Any]) -> None:
    rms.mean = np.asarray(data["mean"], dtype=np.float64)
    rms.var = np.asarray(data["var"], dtype=np.float64)
    rms.count = float(data["count"])


def _numpy_state() -> dict[str, Any]:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        "name": name,
        "keys": [int(k) for k in keys],
        "pos": int(pos),
        "has_gauss": int(has_gauss),
        "cached": float(cached),
    }


def _set_numpy_state(data: Mapping[str, Any]) -> None:
    np.random.set_state(
        (
            data["name"],
            np.asarray(data["keys"], dtype=np.uint32),
            data["pos"],
            data["has_gauss"],
            data["cached"],
        )
    )


def _python_state() -> list[Any]:
    version, internal, gauss = random.getstate()
    return [version, list(internal), gauss]


def _set_python_state(data: Sequence[Any]) -> None:
    random.setstate((data[0], tuple(data[1]), data[2]))


# ---------------------------------------------------------------------------- policies
@dataclass(frozen=True)
class BehaviourPolicy:
    """A saved behaviour policy, ready to act (stochastic by default, as in the data)."""

    recipe: BehaviourRecipe
    chunk: int
    timesteps: int
    eval_return_mean: float
    eval_return_std: float
    folder: Path
    obs_mean: np.ndarray | None
    obs_var: np.ndarray | None
    clip_obs: float
    _model: Any = field(repr=False)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        if self.obs_mean is None or self.obs_var is None:
            return obs.astype(np.float32)
        scaled: np.ndarray = (obs - self.obs_mean) / np.sqrt(self.obs_var + 1e-8)
        clipped: np.ndarray = np.clip(scaled, -self.clip_obs, self.clip_obs).astype(np.float32)
        return clipped

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        action, _ = self._model.predict(self.normalize(obs), deterministic=deterministic)
        result: np.ndarray = np.asarray(action, dtype=np.float32)
        return result

    def describe(self) -> dict[str, Any]:
        return {
            "algorithm": self.recipe.algorithm,
            "checkpoint": str(self.folder),
            "chunk": self.chunk,
            "env_steps": self.timesteps,
            "eval_return_mean": self.eval_return_mean,
            "eval_return_std": self.eval_return_std,
            "eval_episodes": self.recipe.eval_episodes,
            "actions": "sampled from the policy (stochastic), as in evaluation",
        }


def evaluate_policy_returns(
    act: Any, env_id: str, episodes: int, seed: int, deterministic: bool = False
) -> np.ndarray:
    """Undiscounted returns of ``act(obs_batch, deterministic)`` on ``episodes`` envs in
    lockstep, env ``i`` reset with seed ``seed + i``."""
    import gymnasium as gym

    envs = [gym.make(env_id) for _ in range(episodes)]
    obs = np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(envs)])
    returns = np.zeros(episodes)
    alive = np.ones(episodes, dtype=bool)
    while alive.any():
        actions = act(obs, deterministic)
        for i in np.flatnonzero(alive):
            next_obs, reward, terminated, truncated, _ = envs[i].step(actions[i])
            returns[i] += float(reward)
            obs[i] = next_obs
            if terminated or truncated:
                alive[i] = False
    for env in envs:
        env.close()
    return returns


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

    def _check_recipe(self) -> None:
        stored = self.folder / "recipe.json"
        wanted = {"recipe": self.recipe.to_json(), "seed": self.seed}
        if stored.is_file():
            found = json.loads(stored.read_text())
            if found != wanted:
                raise ValueError(
                    f"{self.folder} was trained with another recipe or seed "
                    f"({stored}); delete the folder or pick another seed"
                )
        else:
            self.folder.mkdir(parents=True, exist_ok=True)
            write_json(stored, wanted)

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
        import torch

        self._check_recipe()
        last = self.recipe.num_chunks - 1 if until_chunk is None else until_chunk
        latest = self.latest_chunk()
        start = 0 if latest is None else latest + 1
        if start > last:
            return
        self._check_versions(fresh=latest is None)
        # One thread while the agent trains (its results depend on the thread count); the
        # caller's count is put back after, or a build followed by training in the same
        # process (the main job) trained at one thread on a 2-core machine.
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            self._train_chunks(start, last)
        finally:
            torch.set_num_threads(threads)

    def _train_chunks(self, start: int, last: int) -> None:
        env, recorder = _make_train_env(self.recipe)
        model = _new_model(self.recipe, env, self.seed)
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
        tensors, optimizer_meta = _model_tensors(model)
        save_file(tensors, str(tmp / "policy.safetensors"))
        vecnorm = None
        if isinstance(env, VecNormalize):
            vecnorm = {
                "obs_rms": _running_mean_std(env.obs_rms),
                "ret_rms": _running_mean_std(env.ret_rms),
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
            "rng_numpy": _numpy_state(),
            "rng_python": _python_state(),
            "evaluation": evaluation,
            "returns": returns.tolist(),
        }
        _save_episodes(tmp / "rollouts.npz", episodes)
        if self.recipe.algorithm == "sac":
            _save_replay(tmp / "replay.npz", model.replay_buffer)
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
        _restore_model(model, tensors, state["optimizers"])
        model.num_timesteps = int(state["num_timesteps"])
        model._n_updates = int(state["n_updates"])
        if isinstance(env, VecNormalize):
            _set_running_mean_std(env.obs_rms, state["vecnormalize"]["obs_rms"])
            _set_running_mean_std(env.ret_rms, state["vecnormalize"]["ret_rms"])
        if self.recipe.algorithm == "sac":
            _load_replay(folder / "replay.npz", model.replay_buffer)
        _set_numpy_state(state["rng_numpy"])
        _set_python_state(state["rng_python"])

    # ---------------------------------------------------------------- reading back
    def policy(self, chunk: int) -> BehaviourPolicy:
        """The policy saved at ``chunk``, for data collection."""
        from safetensors.torch import load_file

        folder = self.chunk_dir(chunk)
        if not (folder / "state.json").is_file():
            raise FileNotFoundError(f"no behaviour checkpoint {folder}")
        state = json.loads((folder / "state.json").read_text())
        env, _ = _make_train_env(self.recipe)
        model = _new_model(self.recipe, env, self.seed)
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
            episodes.extend(_load_episodes(self.chunk_dir(chunk) / "rollouts.npz"))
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


# ---------------------------------------------------------------------------- files
def _save_episodes(path: Path, episodes: Sequence[Episode]) -> None:
    arrays: dict[str, Any]
    if episodes:
        arrays = EpisodeDataset.from_episodes(episodes).arrays()
    else:
        arrays = {"episode_starts": np.zeros(1, dtype=np.int64)}
    with path.open("wb") as handle:
        np.savez(handle, **arrays)


def _load_episodes(path: Path) -> list[Episode]:
    with np.load(path, allow_pickle=False) as data:
        if data["episode_starts"].shape[0] == 1:
            return []
        dataset = EpisodeDataset.from_arrays({name: data[name] for name in data.files})
    return dataset.episodes()


_REPLAY_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def _save_replay(path: Path, buffer: Any) -> None:
    size = buffer.buffer_size if buffer.full else buffer.pos
    arrays = {name: getattr(buffer, name)[:size] for name in _REPLAY_FIELDS}
    arrays["position"] = np.array([buffer.pos, int(buffer.full)], dtype=np.int64)
    with path.open("wb") as handle:
        np.savez(handle, **arrays)


def _load_replay(path: Path, buffer: Any) -> None:
    with np.load(path, allow_pickle=False) as data:
        pos, full = (int(v) for v in data["position"])
        for name in _REPLAY_FIELDS:
            values = data[name]
            getattr(buffer, name)[: values.shape[0]] = values
    buffer.pos, buffer.full = pos, bool(full)
