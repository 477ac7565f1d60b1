"""One validator for every dataset source (DATA.md, "Validation on load").

Loaders turn a file into flat arrays plus episode boundaries and hand them to
:func:`validated`, which either returns an :class:`EpisodeDataset` or raises a
:class:`DatasetError` naming the file, the field and the first bad index.
Nothing is dropped or repaired unless the caller asks (``close_open_last_episode``),
and then the repair is recorded in the dataset's metadata.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from doctor_rl.data.dataset import EpisodeDataset


class DatasetError(Exception):
    """A dataset that cannot be used, with where the problem is."""

    def __init__(
        self, source: str, message: str, field: str | None = None, index: int | None = None
    ) -> None:
        self.source = source
        self.field = field
        self.index = index
        self.message = message
        where = [f"field '{field}'"] if field is not None else []
        if index is not None:
            where.append(f"index {index}")
        location = f" [{', '.join(where)}]" if where else ""
        super().__init__(f"{source}{location}: {message}")

    def __reduce__(self) -> tuple[Any, ...]:
        # Pickled with its own fields (Exception's default re-calls __init__ with the
        # formatted text only): a refusal raised in a Ray worker reaches the driver.
        return (type(self), (self.source, self.message, self.field, self.index))


class DatasetNotFoundError(DatasetError):
    """The dataset is not on this machine; the message says how to get it."""


@dataclass(frozen=True)
class ExpectedShapes:
    """Observation and action sizes of the evaluation environment."""

    obs_dim: int | None = None
    act_dim: int | None = None


def _as_float(source: str, name: str, value: Any, ndim: int) -> NDArray[np.float32]:
    array = np.asarray(value)
    if array.dtype.kind not in "fiub":
        raise DatasetError(source, f"has non-numeric dtype {array.dtype}", field=name)
    if ndim == 1 and array.ndim == 2 and array.shape[1] == 1:
        array = array[:, 0]
    if array.ndim != ndim:
        raise DatasetError(source, f"must be {ndim}-D, got shape {tuple(array.shape)}", field=name)
    return array.astype(np.float32, copy=False)


def _as_bool(source: str, name: str, value: Any) -> NDArray[np.bool_]:
    array = np.asarray(value)
    if array.ndim == 2 and array.shape[1] == 1:
        array = array[:, 0]
    if array.ndim != 1:
        raise DatasetError(source, f"must be 1-D, got shape {tuple(array.shape)}", field=name)
    if array.dtype.kind not in "biuf":
        raise DatasetError(source, f"has non-boolean dtype {array.dtype}", field=name)
    if array.dtype.kind != "b":
        bad = np.flatnonzero((array != 0) & (array != 1))
        if bad.size:
            raise DatasetError(source, "must be 0 or 1", field=name, index=int(bad[0]))
    return array.astype(np.bool_)


def _first_non_finite(array: NDArray[Any]) -> int | None:
    finite = np.isfinite(array)
    if finite.all():
        return None
    rows = finite.reshape(finite.shape[0], -1).all(axis=1)
    return int(np.flatnonzero(~rows)[0])


def validated(
    source: str,
    *,
    observations: Any,
    actions: Any,
    rewards: Any,
    terminations: Any,
    truncations: Any,
    episode_starts: Any | None = None,
    final_observations: Any | None = None,
    next_observations: Any | None = None,
    expected: ExpectedShapes | None = None,
    close_open_last_episode: bool = False,
    metadata: dict[str, Any] | None = None,
) -> EpisodeDataset:
    """Check every rule of DATA.md and build the dataset.

    ``episode_starts`` gives explicit boundaries (Minari episodes); without it the
    steps are split after every termination or truncation (D4RL HDF5). With
    explicit boundaries, an end flag inside an episode is an error too. Each
    episode's final observation comes from ``final_observations`` (one row per
    episode) or from ``next_observations`` (one row per step, D4RL).
    """
    observations = _as_float(source, "observations", observations, 2)
    actions = _as_float(source, "actions", actions, 2)
    rewards = _as_float(source, "rewards", rewards, 1)
    terminations = _as_bool(source, "terminals", terminations)
    truncations = _as_bool(source, "timeouts", truncations)
    n = rewards.shape[0]
    if n == 0:
        raise DatasetError(source, "holds no steps", field="rewards")
    for name, array in (
        ("observations", observations),
        ("actions", actions),
        ("terminals", terminations),
        ("timeouts", truncations),
    ):
        if array.shape[0] != n:
            raise DatasetError(
                source,
                f"has {array.shape[0]} rows but rewards has {n}",
                field=name,
                index=min(array.shape[0], n),
            )
    for name, array in (("observations", observations), ("actions", actions), ("rewards", rewards)):
        bad = _first_non_finite(array)
        if bad is not None:
            raise DatasetError(source, "is not finite (NaN or inf)", field=name, index=bad)
    if expected is not None:
        if expected.obs_dim is not None and observations.shape[1] != expected.obs_dim:
            raise DatasetError(
                source,
                f"has size {observations.shape[1]} per step, the task's environment "
                f"expects {expected.obs_dim}",
                field="observations",
            )
        if expected.act_dim is not None and actions.shape[1] != expected.act_dim:
            raise DatasetError(
                source,
                f"has size {actions.shape[1]} per step, the task's environment "
                f"expects {expected.act_dim}",
                field="actions",
            )

    ends = terminations | truncations
    meta = dict(metadata or {})
    if episode_starts is None:
        if not ends[-1]:
            if not close_open_last_episode:
                last_end = np.flatnonzero(ends)
                first_open = int(last_end[-1]) + 1 if last_end.size else 0
                raise DatasetError(
                    source,
                    "the last episode has no terminal or timeout (the file may be cut short; "
                    "pass close_open_last_episode / --close-last-episode to mark it truncated)",
                    field="timeouts",
                    index=first_open,
                )
            truncations = truncations.copy()
            truncations[-1] = True
            ends = terminations | truncations
            meta.setdefault("repairs", []).append(
                f"last episode had no end: step {n - 1} marked as a timeout"
            )
        starts = np.concatenate([[0], np.flatnonzero(ends) + 1]).astype(np.int64)
    else:
        starts = np.asarray(episode_starts, dtype=np.int64)
        if starts[0] != 0 or starts[-1] != n or np.any(np.diff(starts) <= 0):
            raise DatasetError(source, "episode boundaries are inconsistent", field="episodes")
        last_steps = starts[1:] - 1
        open_episodes = np.flatnonzero(~ends[last_steps])
        if open_episodes.size:
            index = int(open_episodes[0])
            raise DatasetError(
                source,
                f"episode {index} ends without a termination or truncation",
                field="terminations",
                index=int(last_steps[index]),
            )
        inner = ends.copy()
        inner[last_steps] = False
        if inner.any():
            raise DatasetError(
                source,
                "an episode is marked as ended before its last step",
                field="terminations",
                index=int(np.flatnonzero(inner)[0]),
            )

    if next_observations is not None:
        next_obs = _as_float(source, "next_observations", next_observations, 2)
        if next_obs.shape != observations.shape:
            raise DatasetError(
                source,
                f"has shape {tuple(next_obs.shape)}, observations {tuple(observations.shape)}",
                field="next_observations",
                index=min(next_obs.shape[0], n),
            )
        final_observations = next_obs[starts[1:] - 1]
        bad = _first_non_finite(final_observations)
        if bad is not None:
            raise DatasetError(
                source,
                "is not finite",
                field="next_observations",
                index=int(starts[1:][bad] - 1),
            )
    finals = None
    if final_observations is not None:
        finals = _as_float(source, "final_observations", final_observations, 2)
        if finals.shape != (starts.shape[0] - 1, observations.shape[1]):
            raise DatasetError(
                source,
                f"has shape {tuple(finals.shape)}, expected one observation per episode",
                field="final_observations",
            )
        bad = _first_non_finite(finals)
        if bad is not None:
            raise DatasetError(source, "is not finite", field="final_observations", index=bad)
    # Finite rewards can still sum past float32 (returns, return-to-go and the return
    # scale are float32 in training): 3e38 per step trains to NaN weights.
    magnitude = np.add.reduceat(np.abs(rewards.astype(np.float64)), starts[:-1])
    too_large = np.flatnonzero(magnitude >= np.finfo(np.float32).max)
    if too_large.size:
        episode = int(too_large[0])
        raise DatasetError(
            source,
            f"episode {episode}'s rewards sum to {magnitude[episode]:.3g} in magnitude, beyond "
            f"float32 ({np.finfo(np.float32).max:.3g}): its return cannot be represented",
            field="rewards",
            index=int(starts[episode]),
        )

    return EpisodeDataset(
        observations=observations,
        actions=actions,
        rewards=rewards,
        terminations=terminations,
        truncations=truncations,
        episode_starts=starts,
        final_observations=finals,
        source=source,
        metadata=meta,
    )
