"""Loading datasets: Minari ids, D4RL-format HDF5 files, and task names.

Every loader ends in :func:`doctor_rl.data.validate.validated`, so a dataset that
reaches training has passed the same checks whatever its source.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from doctor_rl.data import minari_io
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.validate import DatasetError, DatasetNotFoundError, ExpectedShapes, validated
from doctor_rl.files import atomic_path
from doctor_rl.tasks import TASKS, Task, get_task

D4RL_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts")
HDF5_SUFFIXES = (".hdf5", ".h5")


def _expected(task: Task | None) -> ExpectedShapes | None:
    return None if task is None else ExpectedShapes(task.obs_dim, task.act_dim)


def _resolve_task(task: str | Task | None) -> Task | None:
    return get_task(task) if isinstance(task, str) else task


def load_hdf5(
    path: str | Path,
    task: str | Task | None = None,
    *,
    close_open_last_episode: bool = False,
) -> EpisodeDataset:
    """A D4RL-format HDF5 file: flat ``observations, actions, rewards, terminals,
    timeouts`` (and optional ``next_observations``), split into episodes after every
    terminal or timeout."""
    import h5py

    resolved = _resolve_task(task)
    source = str(path)
    if not Path(path).is_file():
        raise DatasetNotFoundError(source, "no such file")
    arrays: dict[str, Any] = {}
    try:
        with h5py.File(path, "r") as file:
            for key in (*D4RL_KEYS, "next_observations"):
                if key not in file:
                    if key == "next_observations":
                        continue
                    raise DatasetError(
                        source,
                        f"is missing (a D4RL file needs all of {', '.join(D4RL_KEYS)})",
                        field=key,
                    )
                node = file[key]
                if not isinstance(node, h5py.Dataset):
                    raise DatasetError(source, "is a group, expected an array", field=key)
                try:
                    arrays[key] = node[()]
                except (OSError, ValueError, TypeError) as exc:
                    raise DatasetError(source, f"cannot be read ({exc})", field=key) from None
    except OSError as exc:
        raise DatasetError(source, f"is not a readable HDF5 file ({exc})") from None
    dataset = validated(
        source,
        observations=arrays["observations"],
        actions=arrays["actions"],
        rewards=arrays["rewards"],
        terminations=arrays["terminals"],
        truncations=arrays["timeouts"],
        next_observations=arrays.get("next_observations"),
        expected=_expected(resolved),
        close_open_last_episode=close_open_last_episode,
        metadata={"format": "d4rl-hdf5"},
    )
    return dataset


def _flat_observations(source: str, observations: Any, task: Task | None, index: int) -> Any:
    if not isinstance(observations, dict):
        return observations
    key = task.obs_key if task is not None else None
    if key is None and "observation" in observations:
        key = "observation"
    if key is None or key not in observations:
        raise DatasetError(
            source,
            f"observations are a dict with keys {sorted(observations)}; the task does not say "
            "which one is the observation",
            field="observations",
            index=index,
        )
    return observations[key]


def missing_minari_message(dataset_id: str) -> str:
    return (
        f"Minari dataset {dataset_id} is not in {minari_io.datasets_root()}. "
        f"Get it with `minari download {dataset_id}` on a machine with internet "
        "(then copy the folder here), or point MINARI_DATASETS_PATH at a folder that has it"
    )


def _check_spaces_are_stored(source: str, metadata_path: Path) -> None:
    """Refuse a Minari folder whose ``metadata.json`` does not store both spaces.

    Without them Minari rebuilds the environment from the dataset's ``env_spec``
    (``gymnasium.make``), which imports and calls whatever entry point the folder
    names — code from the dataset. doctor-rl never constructs anything a dataset names:
    environments come from the task registry only."""
    try:
        metadata = json.loads(metadata_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(
            f"{source}: {metadata_path}", f"cannot be read ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(metadata, dict):
        raise DatasetError(
            f"{source}: {metadata_path}",
            f"must hold a JSON object, not a {type(metadata).__name__}",
        )
    for key in ("observation_space", "action_space"):
        if not isinstance(metadata.get(key), str):
            raise DatasetError(
                f"{source}: {metadata_path}",
                f"has no serialised {key}; refusing to rebuild it from the dataset's env_spec "
                "(that would import and run the entry point the dataset names)",
                field=key,
            )


def load_minari(
    dataset_id: str,
    task: str | Task | None = None,
) -> EpisodeDataset:
    """A local Minari dataset by id (no download is attempted, nothing the dataset names
    is imported or constructed: see :func:`_check_spaces_are_stored`)."""
    import minari

    resolved = _resolve_task(task)
    if not minari_io.is_local(dataset_id):
        raise DatasetNotFoundError(dataset_id, missing_minari_message(dataset_id))
    source = f"minari:{dataset_id} ({minari_io.dataset_path(dataset_id)})"
    _check_spaces_are_stored(source, minari_io.dataset_path(dataset_id) / "data" / "metadata.json")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            dataset = minari.load_dataset(dataset_id)
        metadata = dict(dataset.storage.metadata)
        observations, actions, rewards, terminations, truncations, finals = [], [], [], [], [], []
        for index, episode in enumerate(dataset.iterate_episodes()):
            obs = np.asarray(_flat_observations(source, episode.observations, resolved, index))
            length = len(episode.rewards)
            if obs.shape[0] != length + 1:
                raise DatasetError(
                    source,
                    f"episode {index} has {obs.shape[0]} observations for {length} steps "
                    "(Minari stores one more observation than steps)",
                    field="observations",
                    index=index,
                )
            observations.append(obs[:-1])
            finals.append(obs[-1])
            actions.append(np.asarray(episode.actions))
            rewards.append(np.asarray(episode.rewards))
            terminations.append(np.asarray(episode.terminations))
            truncations.append(np.asarray(episode.truncations))
    except DatasetError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise DatasetError(source, f"cannot be read ({type(exc).__name__}: {exc})") from None
    if not rewards:
        raise DatasetError(source, "holds no episodes", field="episodes")
    lengths = [len(r) for r in rewards]
    return validated(
        source,
        observations=np.concatenate(observations),
        actions=np.concatenate(actions),
        rewards=np.concatenate(rewards),
        terminations=np.concatenate(terminations),
        truncations=np.concatenate(truncations),
        episode_starts=np.concatenate([[0], np.cumsum(lengths)]),
        final_observations=np.stack(finals),
        expected=_expected(resolved),
        metadata=metadata,
    )


def resolve_source(spec: str, task: str | None = None) -> tuple[str, str, Task | None]:
    """What ``spec`` names: ``("hdf5", path, task)``, ``("minari", id, task)``.

    ``spec`` is a path to an HDF5 file, a task name (its locally built dataset, else
    its official Minari dataset, whichever is on this machine), or a Minari id.
    """
    resolved = get_task(task) if task is not None else None
    if spec.endswith(HDF5_SUFFIXES) or Path(spec).is_file():
        return "hdf5", spec, resolved
    if spec in TASKS:
        named = TASKS[spec]
        resolved = resolved or named
        candidates = [named.local_dataset_id] + ([named.minari_id] if named.minari_id else [])
        for dataset_id in candidates:
            if minari_io.is_local(dataset_id):
                return "minari", dataset_id, resolved
        hint = (
            f"build it with `doctor-rl data build {spec}`"
            if named.family == "maze2d"
            else ("its local build is not available yet")
        )
        official = (
            f", or get the official one with `minari download {named.minari_id}`"
            if named.minari_id
            else ""
        )
        raise DatasetNotFoundError(
            spec, f"no dataset for task {spec} in {minari_io.datasets_root()}: {hint}{official}"
        )
    return "minari", spec, resolved


def load(
    spec: str, task: str | None = None, *, close_open_last_episode: bool = False
) -> EpisodeDataset:
    """Load whatever ``spec`` names (see :func:`resolve_source`), validated for ``task``."""
    kind, name, resolved = resolve_source(spec, task)
    if kind == "hdf5":
        return load_hdf5(name, resolved, close_open_last_episode=close_open_last_episode)
    return load_minari(name, resolved)


def save_hdf5(dataset: EpisodeDataset, path: str | Path) -> Path:
    """Write ``dataset`` as a D4RL-format HDF5 file (atomically: temporary name, then rename).

    Episode ends go to ``terminals`` / ``timeouts``; ``next_observations`` is written
    when each episode's final observation is known, so a round trip is exact.
    """
    import h5py

    target = Path(path)
    with atomic_path(target) as tmp, h5py.File(tmp, "w") as file:
        file["observations"] = dataset.observations
        file["actions"] = dataset.actions
        file["rewards"] = dataset.rewards
        file["terminals"] = dataset.terminations
        file["timeouts"] = dataset.truncations
        if dataset.final_observations is not None:
            next_obs = np.empty_like(dataset.observations)
            next_obs[:-1] = dataset.observations[1:]
            next_obs[dataset.episode_starts[1:] - 1] = dataset.final_observations
            file["next_observations"] = next_obs
    return target
