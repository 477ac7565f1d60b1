"""Writing an :class:`EpisodeDataset` as a Minari dataset, atomically.

Minari writes straight into ``<datasets root>/<id>/``; an interrupted write would
leave a folder that Minari lists as a dataset. So the dataset is written under a
hidden sibling folder of the root (``MINARI_DATASETS_PATH`` pointed there for the
call) and renamed into place only when complete.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import uuid
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from doctor_rl.core.files import DiskFull, disk_full, is_disk_full, lock_file, locked
from doctor_rl.data.dataset import EpisodeDataset

AUTHOR = "doctor-rl"
AUTHOR_EMAIL = "doctor-rl@users.noreply.invalid"
CODE_PERMALINK = "doctor-rl (see metadata['doctor_rl']['code_version'])"


def datasets_root() -> Path:
    """The user's Minari folder: ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``."""
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


def dataset_path(dataset_id: str) -> Path:
    return datasets_root() / dataset_id


def is_local(dataset_id: str) -> bool:
    return (dataset_path(dataset_id) / "data").is_dir()


@contextlib.contextmanager
def _minari_root(path: Path) -> Iterator[None]:
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if previous is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def write_minari_dataset(
    dataset: EpisodeDataset,
    dataset_id: str,
    metadata: dict[str, Any],
    *,
    description: str,
    action_bounds: tuple[float, float] = (-1.0, 1.0),
    ref_scores: tuple[float, float] | None = None,
    overwrite: bool = False,
) -> Path:
    """Write ``dataset`` under ``dataset_id`` in the user's Minari folder; return its path.

    ``metadata`` is stored under the key ``doctor_rl`` of Minari's metadata;
    ``ref_scores`` (min, max) as Minari's ``ref_min_score`` / ``ref_max_score``, so
    ``minari.get_normalized_score`` works on the result.
    """
    if dataset.final_observations is None:
        raise ValueError("writing a Minari dataset needs each episode's final observation")
    root = datasets_root()
    final_path = root / dataset_id
    if final_path.exists() and not overwrite:
        raise FileExistsError(
            f"Minari dataset {dataset_id} already exists at {final_path}; "
            "pass --force to replace it"
        )
    root.mkdir(parents=True, exist_ok=True)
    staging_root = root.parent / f".{root.name}-doctor-rl-staging"
    remove_stale_staging(staging_root, root)
    staging = staging_root / uuid.uuid4().hex
    # Held while this write stages (the kernel drops it if the process is killed), so the
    # next build can tell a killed build's leftovers from a write in progress.
    try:
        with locked(staging), _disk_full_named(final_path, dataset_id):
            staging.mkdir(parents=True)
            _write_staged(
                staging,
                root,
                final_path,
                dataset,
                dataset_id,
                metadata,
                description,
                action_bounds,
                ref_scores,
            )
    finally:
        lock_file(staging).unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            staging_root.rmdir()  # only when no other build is staging there
    return final_path


@contextlib.contextmanager
def _disk_full_named(final_path: Path, dataset_id: str) -> Iterator[None]:
    """A full disk while staging (HDF5 says so in its own words) as one line; the staging
    folder is removed and a dataset already at ``final_path`` stays as it was."""
    try:
        yield
    except Exception as exc:
        if is_disk_full(exc) and not isinstance(exc, DiskFull):
            kept = f"the dataset already at {final_path} is kept" if final_path.exists() else ""
            raise disk_full(exc, f"Minari dataset {dataset_id}", kept) from exc
        raise


def remove_stale_staging(staging_root: Path, root: Path) -> list[Path]:
    """Remove the staging folders of writes that were killed (no process holds their
    lock); a write in progress in another process is left alone. A ``--force`` rebuild
    killed between moving the old dataset aside and moving the new one in leaves the old
    one in its staging folder: it is put back first. Returns the folders removed."""
    removed: list[Path] = []
    if not staging_root.is_dir():
        return removed
    for folder in sorted(staging_root.iterdir()):
        if not folder.is_dir():
            continue
        with locked(folder, wait=False) as claimed:
            if claimed:
                _restore_replaced(folder / "replaced", root)
                shutil.rmtree(folder, ignore_errors=True)
                removed.append(folder)
        if claimed:
            lock_file(folder).unlink(missing_ok=True)
    return removed


def _restore_replaced(replaced: Path, root: Path) -> None:
    if not replaced.is_dir():
        return
    try:
        dataset_id = json.loads((replaced / "data" / "metadata.json").read_text())["dataset_id"]
    except (OSError, ValueError, KeyError, TypeError):
        return  # not a dataset we can place; removed with its staging folder
    if not isinstance(dataset_id, str) or ".." in Path(dataset_id).parts:
        return
    target = root / dataset_id
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        replaced.rename(target)


def _write_staged(
    staging: Path,
    root: Path,
    final_path: Path,
    dataset: EpisodeDataset,
    dataset_id: str,
    metadata: dict[str, Any],
    description: str,
    action_bounds: tuple[float, float],
    ref_scores: tuple[float, float] | None,
) -> None:
    import gymnasium as gym
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer

    try:
        buffers = []
        for index, episode in enumerate(dataset.episodes()):
            assert episode.final_observation is not None
            buffers.append(
                EpisodeBuffer(
                    id=index,
                    observations=np.concatenate(
                        [episode.observations, episode.final_observation[None]]
                    ),
                    actions=episode.actions,
                    rewards=episode.rewards,
                    terminations=episode.terminations,
                    truncations=episode.truncations,
                )
            )
        box = gym.spaces.Box(-np.inf, np.inf, shape=(dataset.obs_dim,), dtype=np.float32)
        actions = gym.spaces.Box(*action_bounds, shape=(dataset.act_dim,), dtype=np.float32)
        with _minari_root(staging), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            created = minari.create_dataset_from_buffers(
                dataset_id=dataset_id,
                buffer=buffers,
                observation_space=box,
                action_space=actions,
                algorithm_name=str(metadata.get("recipe", {}).get("name", "doctor-rl")),
                author=AUTHOR,
                author_email=AUTHOR_EMAIL,
                code_permalink=CODE_PERMALINK,
                description=description,
            )
            extra: dict[str, Any] = {"doctor_rl": metadata}
            if ref_scores is not None:
                extra["ref_min_score"], extra["ref_max_score"] = ref_scores
            created.storage.update_metadata(extra)
        namespace = dataset_id.rsplit("/", 1)[0] if "/" in dataset_id else None
        if namespace is not None:
            with _minari_root(root):
                from minari.namespace import create_namespace, list_local_namespaces

                if namespace not in list_local_namespaces():
                    create_namespace(namespace)
        final_path.parent.mkdir(parents=True, exist_ok=True)
        if final_path.exists():
            # Replace: move the old one aside first, so a crash leaves one complete copy.
            final_path.rename(staging / "replaced")
        (staging / dataset_id).rename(final_path)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
