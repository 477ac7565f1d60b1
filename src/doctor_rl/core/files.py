"""Atomic writes: a temporary name beside the target, then a rename, so a reader never
sees a half-written file."""

from __future__ import annotations

import csv
import errno
import fcntl
import json
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

# What a full disk (or a full quota) raises, and how other libraries spell it in their
# messages (safetensors: "os error 28"; HDF5: "errno = 28").
DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)
_DISK_FULL_TEXT = (
    "no space left on device",
    "disk quota exceeded",
    "os error 28",
    "errno = 28",
    "os error 122",
    "errno = 122",
)


class DiskFull(OSError):
    """A write that ran out of space; what it was writing was removed, not kept half."""


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` (or what caused it) says the disk or the quota is full."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, OSError) and seen.errno in DISK_FULL_ERRNOS:
            return True
        if any(text in str(seen).lower() for text in _DISK_FULL_TEXT):
            return True
        seen = seen.__cause__ or seen.__context__
    return False


def disk_full(exc: BaseException, writing: Path | str, kept: str = "") -> DiskFull:
    """The one-line error of a write of ``writing`` that hit a full disk."""
    return DiskFull(
        errno.ENOSPC,
        f"no space left on device while writing {writing}: nothing half-written was kept"
        f"{'; ' + kept if kept else ''}. Free some space and run the command again",
    )


def disk_message(exc: OSError) -> str:
    """What the command line says about ``exc``: the disk-full sentence, or the error."""
    if isinstance(exc, DiskFull):
        return str(exc.strerror)
    if is_disk_full(exc):
        return str(disk_full(exc, exc.filename or "a file").strerror)
    return str(exc)


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary name beside ``path`` to write to; renamed onto ``path`` when the
    block ends normally, removed if it raises (a full disk is raised as
    :class:`DiskFull`, naming ``path``; the file there before is left as it was). The
    name carries the process id: two processes writing the same target (two sweeps
    into one folder) must not rename each other's half-written file away."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    except Exception as exc:
        if is_disk_full(exc) and not isinstance(exc, DiskFull):
            kept = f"{path.name} is as it was" if path.exists() else ""
            raise disk_full(exc, path, kept) from exc
        raise
    finally:
        tmp.unlink(missing_ok=True)


def write_text_atomic(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json(path: Path, payload: dict[str, Any]) -> None:
    write_text_atomic(path, json.dumps(payload, indent=2) + "\n")


def lock_file(path: Path) -> Path:
    return path.with_name(f".{path.name}.lock")


def held_elsewhere(path: Path) -> bool:
    """Whether another process holds ``locked(path)`` now. Writes nothing (a dry run
    asks this): no lock file means nobody holds it."""
    if not lock_file(path).exists():
        return False
    with locked(path, wait=False) as claimed:  # the file exists: opening it writes nothing
        return not claimed


@contextmanager
def locked(path: Path, wait: bool = True) -> Iterator[bool]:
    """Hold an exclusive lock on ``path`` (through ``.NAME.lock`` beside it) for the
    duration of the block; other processes calling ``locked`` on it wait. With
    ``wait=False`` a lock held elsewhere is not waited for: the block runs without it
    and gets ``False`` (``True`` when it holds the lock). The lock is the kernel's
    (``flock``): it goes with the process, so one killed mid-block leaves none behind."""
    lock = lock_file(path)
    lock.parent.mkdir(parents=True, exist_ok=True)
    with lock.open("a") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def update_json(path: Path, change: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    """Read ``path`` (``{}`` if absent), let ``change`` edit it in place, write it back —
    all under ``locked(path)``, so two processes updating one file do not lose each
    other's edits (a plain read-modify-write did: two sweeps into one folder)."""
    with locked(path):
        payload: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {}
        change(payload)
        write_json(path, payload)
    return payload


def truncate_csv(path: Path, column: str, last: int) -> None:
    """Drop the rows of a log whose ``column`` is past ``last`` (the checkpoint a run
    resumes from), and a last row cut short, so a resumed run's log reads as if it had
    never stopped; rewritten atomically."""
    if not path.exists():
        return
    with path.open() as f:
        reader = csv.DictReader(f)
        fields = list(reader.fieldnames or [])
        # A last line cut short (a process killed, or a disk that filled, mid-write) has
        # missing fields: it is dropped with the rows after the checkpoint.
        kept = [
            row
            for row in reader
            if None not in row.values() and row[column].isdigit() and int(row[column]) <= last
        ]
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        if fields:
            writer.writeheader()
            writer.writerows(kept)
