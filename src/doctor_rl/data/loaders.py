"""Loading datasets: Minari ids, D4RL-format HDF5 files, and task names.

Every loader ends in :func:`doctor_rl.data.validate.validated`, so a dataset that
reaches training has passed the same checks whatever its source.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from doctor_rl.core.files import atomic_path
from doctor_rl.data import minari_io
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.validate import DatasetError, DatasetNotFoundError, ExpectedShapes, validated
from doctor_rl.tasks import TASKS, Task, get_task

D4RL_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts")
HDF5_SUFFIXES = (".hdf5", ".h5")
MINARI_FORMATS = ("hdf5", "arrow")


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
            nodes: dict[str, Any] = {}
            for key in (*D4RL_KEYS, "next_observations"):
                if key not in file:
                    if key == "next_observations":
                        continue
                    raise DatasetError(
                        source,
                        f"is missing (a D4RL file needs all of {', '.join(D4RL_KEYS)})",
                        field=key,
                    )
                try:
                    node = file[key]
                except (KeyError, OSError) as exc:  # a dangling soft or external link
                    raise DatasetError(
                        source, f"is a link to nothing readable ({exc})", field=key
                    ) from None
                if not isinstance(node, h5py.Dataset):
                    raise DatasetError(source, "is a group, expected an array", field=key)
                nodes[key] = node
            _check_declared_sizes(source, nodes)
            for key, node in nodes.items():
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


def _check_declared_sizes(source: str, nodes: dict[str, Any]) -> None:
    """Refuse, before reading a byte, arrays whose declared lengths disagree or whose
    total size exceeds this machine's memory (a header declaring 1e12 rows ended in a
    MemoryError)."""
    rows = {key: (node.shape[0] if node.shape else 0) for key, node in nodes.items()}
    for key, count in rows.items():
        if count != rows["rewards"]:
            raise DatasetError(
                source,
                f"declares {count} rows but rewards declares {rows['rewards']}",
                field=key,
                index=min(count, rows["rewards"]),
            )
    total = sum(int(node.size) * node.dtype.itemsize for node in nodes.values())
    memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if total > memory:
        raise DatasetError(
            source,
            f"declares {total / 2**30:.1f} GiB of arrays, more than this machine's "
            f"{memory / 2**30:.1f} GiB of memory",
        )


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


def _read_metadata(source: str, metadata_path: Path) -> dict[str, Any]:
    """A Minari folder's ``metadata.json``, refused unless it stores both spaces, in a
    format this machine reads, with a count of episodes that matches what is stored.

    Without the spaces Minari rebuilds the environment from the dataset's ``env_spec``
    (``gymnasium.make``), which imports and calls whatever entry point the folder
    names — code from the dataset. doctor-rl never constructs anything a dataset names:
    environments come from the task registry only."""
    where = f"{source}: {metadata_path}"
    try:
        metadata = json.loads(metadata_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(where, f"cannot be read ({type(exc).__name__}: {exc})") from None
    if not isinstance(metadata, dict):
        raise DatasetError(where, f"must hold a JSON object, not a {type(metadata).__name__}")
    for key in ("observation_space", "action_space"):
        if not isinstance(metadata.get(key), str):
            raise DatasetError(
                where,
                f"has no serialised {key}; refusing to rebuild it from the dataset's env_spec "
                "(that would import and run the entry point the dataset names)",
                field=key,
            )
    data_format = metadata.get("data_format", "hdf5")
    if data_format not in MINARI_FORMATS:
        raise DatasetError(
            where,
            f"is in format {data_format!r}; Minari stores {' or '.join(MINARI_FORMATS)}",
            field="data_format",
        )
    if data_format == "arrow":
        try:
            import pyarrow  # type: ignore[import-not-found]  # noqa: F401
        except ImportError:
            raise DatasetError(
                where,
                "is in Minari's arrow format, which needs pyarrow: pip install 'minari[arrow]'",
                field="data_format",
            ) from None
    for key in ("total_episodes", "total_steps"):
        value = metadata.get(key)
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise DatasetError(where, f"must be a non-negative integer, got {value!r}", field=key)
    if data_format == "hdf5":
        stored = _stored_episodes(source, metadata_path.parent / "main_data.hdf5")
        if stored != metadata["total_episodes"]:
            raise DatasetError(
                where,
                f"says {metadata['total_episodes']} episodes, the data file stores {stored} "
                "(Minari would read only the first total_episodes)",
                field="total_episodes",
            )
    return metadata


def _stored_episodes(source: str, path: Path) -> int:
    import h5py

    try:
        with h5py.File(path, "r") as file:
            return sum(1 for key in file if key.startswith("episode_"))
    except OSError as exc:
        raise DatasetError(f"{source}: {path}", f"is not a readable HDF5 file ({exc})") from None


def task_named_by(dataset_id: str, metadata: dict[str, Any]) -> Task | None:
    """The task whose environment a Minari dataset says it is for: our build's id, an
    official dataset's id, or its ``env_spec``'s environment id (read as JSON text only:
    nothing is imported). None when it says nothing we know."""
    for task in TASKS.values():
        if dataset_id in (task.local_dataset_id, task.minari_id):
            return task
    spec = metadata.get("env_spec")
    try:
        env_id = json.loads(spec).get("id") if isinstance(spec, str) else None
    except (json.JSONDecodeError, AttributeError):
        env_id = None
    return next((t for t in TASKS.values() if t.env_id == env_id), None)


def _check_recorded_hash(dataset: EpisodeDataset) -> None:
    """A dataset built here records its content hash; data edited since are refused."""
    built = dataset.metadata.get("doctor_rl")
    if built is None:
        return
    if not isinstance(built, dict):
        raise DatasetError(
            dataset.source, f"must be an object, not a {type(built).__name__}", field="doctor_rl"
        )
    recorded = built.get("content_hash")
    if recorded is not None and recorded != dataset.content_hash():
        raise DatasetError(
            dataset.source,
            f"content hash {dataset.content_hash()} differs from the recorded {recorded} "
            "(the data were changed after they were built)",
            field="content_hash",
        )


def load_minari(
    dataset_id: str,
    task: str | Task | None = None,
) -> EpisodeDataset:
    """A local Minari dataset by id (no download is attempted, nothing the dataset names
    is imported or constructed: see :func:`_read_metadata`)."""
    import minari

    resolved = _resolve_task(task)
    if not minari_io.is_local(dataset_id):
        raise DatasetNotFoundError(dataset_id, missing_minari_message(dataset_id))
    source = f"minari:{dataset_id} ({minari_io.dataset_path(dataset_id)})"
    stored = _read_metadata(source, minari_io.dataset_path(dataset_id) / "data" / "metadata.json")
    resolved = resolved or task_named_by(dataset_id, stored)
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
    except (OSError, KeyError, ValueError, TypeError, AssertionError) as exc:
        # AssertionError: Minari asserts on what it reads (a group where an array belongs).
        detail = (
            "Minari refused its layout: an array missing, or a group where an array belongs"
            if isinstance(exc, AssertionError)
            else f"{type(exc).__name__}: {exc}"
        )
        raise DatasetError(source, f"cannot be read ({detail})") from None
    if not rewards:
        raise DatasetError(source, "holds no episodes", field="episodes")
    lengths = [len(r) for r in rewards]
    if sum(lengths) != stored["total_steps"]:
        raise DatasetError(
            source,
            f"metadata says {stored['total_steps']} steps, the episodes hold {sum(lengths)}",
            field="total_steps",
        )
    dataset = validated(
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
    _check_recorded_hash(dataset)
    return dataset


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


def sizes_checked_against(spec: str, task: str | None = None) -> Task | None:
    """The task whose environment sizes :func:`load` checks ``spec`` against: the one
    given, the task ``spec`` names, or the one a Minari dataset's id or ``env_spec`` names;
    None when nothing says (a bare HDF5 file)."""
    kind, name, resolved = resolve_source(spec, task)
    if resolved is not None or kind != "minari" or not minari_io.is_local(name):
        return resolved
    try:
        metadata = json.loads((minari_io.dataset_path(name) / "data" / "metadata.json").read_text())
    except (OSError, ValueError):
        return None
    return task_named_by(name, metadata) if isinstance(metadata, dict) else None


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
