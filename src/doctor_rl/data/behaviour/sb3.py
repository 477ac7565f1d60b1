"""Stable-Baselines3 plumbing: training environments with a transition recorder, the
agent's tensors and optimizers as safetensors, RNG states as JSON, episodes and replay
buffers as npz."""

from __future__ import annotations

import random
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from doctor_rl.data.behaviour.recipe import BehaviourRecipe
from doctor_rl.data.dataset import Episode, EpisodeDataset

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
def make_train_env(recipe: BehaviourRecipe) -> Any:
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
def new_model(recipe: BehaviourRecipe, env: Any, seed: int) -> Any:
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


def model_tensors(model: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """Every tensor a resume needs (policy, optimizers, SAC's entropy coefficient)."""
    import torch

    from doctor_rl.core.optimizer_state import optimizer_tensors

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


def restore_model(model: Any, tensors: Mapping[str, Any], meta: Mapping[str, Any]) -> None:
    import torch

    from doctor_rl.core.optimizer_state import restore_optimizer

    policy = {k[len("weights.") :]: v for k, v in tensors.items() if k.startswith("weights.")}
    model.policy.load_state_dict(policy)
    if "log_ent_coef" in tensors:
        with torch.no_grad():
            model.log_ent_coef.copy_(tensors["log_ent_coef"])
    for name, optimizer in _optimizers(model).items():
        restore_optimizer(name, optimizer, dict(tensors), meta[name])
    torch.set_rng_state(tensors["rng.torch"])


def running_mean_std(rms: Any) -> dict[str, Any]:
    return {"mean": rms.mean.tolist(), "var": rms.var.tolist(), "count": float(rms.count)}


def set_running_mean_std(rms: Any, data: Mapping[str, Any]) -> None:
    rms.mean = np.asarray(data["mean"], dtype=np.float64)
    rms.var = np.asarray(data["var"], dtype=np.float64)
    rms.count = float(data["count"])


def numpy_state() -> dict[str, Any]:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        "name": name,
        "keys": [int(k) for k in keys],
        "pos": int(pos),
        "has_gauss": int(has_gauss),
        "cached": float(cached),
    }


def set_numpy_state(data: Mapping[str, Any]) -> None:
    np.random.set_state(
        (
            data["name"],
            np.asarray(data["keys"], dtype=np.uint32),
            data["pos"],
            data["has_gauss"],
            data["cached"],
        )
    )


def python_state() -> list[Any]:
    version, internal, gauss = random.getstate()
    return [version, list(internal), gauss]


def set_python_state(data: Sequence[Any]) -> None:
    random.setstate((data[0], tuple(data[1]), data[2]))


# ---------------------------------------------------------------------------- files
def save_episodes(path: Path, episodes: Sequence[Episode]) -> None:
    arrays: dict[str, Any]
    if episodes:
        arrays = EpisodeDataset.from_episodes(episodes).arrays()
    else:
        arrays = {"episode_starts": np.zeros(1, dtype=np.int64)}
    with path.open("wb") as handle:
        np.savez(handle, **arrays)


def load_episodes(path: Path) -> list[Episode]:
    with np.load(path, allow_pickle=False) as data:
        if data["episode_starts"].shape[0] == 1:
            return []
        dataset = EpisodeDataset.from_arrays({name: data[name] for name in data.files})
    return dataset.episodes()


_REPLAY_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def save_replay(path: Path, buffer: Any) -> None:
    size = buffer.buffer_size if buffer.full else buffer.pos
    arrays = {name: getattr(buffer, name)[:size] for name in _REPLAY_FIELDS}
    arrays["position"] = np.array([buffer.pos, int(buffer.full)], dtype=np.int64)
    with path.open("wb") as handle:
        np.savez(handle, **arrays)


def load_replay(path: Path, buffer: Any) -> None:
    with np.load(path, allow_pickle=False) as data:
        pos, full = (int(v) for v in data["position"])
        for name in _REPLAY_FIELDS:
            values = data[name]
            getattr(buffer, name)[: values.shape[0]] = values
    buffer.pos, buffer.full = pos, bool(full)
