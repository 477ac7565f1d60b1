"""What guards a run folder while it is written: one writer at a time, and a clean stop
on Ctrl-C or a scheduler's SIGTERM.

- :func:`run_lock` holds ``RUN/.writer.lock`` (the kernel's ``flock``) for as long as a
  process trains or fine-tunes into ``RUN``. A second writer is refused in one line that
  names the process holding it (its pid, command and start, written into the lock file).
  The lock goes with the process: one killed by SIGKILL leaves a file whose lock nobody
  holds, and the next writer takes it over.
- :class:`StopSignals` turns the first SIGINT / SIGTERM into a request the training loop
  answers at the end of its current step (checkpoint, then :class:`TrainingInterrupted`);
  a second one stops at once (KeyboardInterrupt), without a checkpoint.
"""

from __future__ import annotations

import fcntl
import json
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any

LOCK_NAME = ".writer.lock"


class RunBusy(ValueError):
    """Another process writes this run folder now."""


class TrainingInterrupted(Exception):
    """Training stopped on a signal after checkpointing its last step."""

    def __init__(self, signum: int, step: int, run_dir: Path, how_to_resume: str):
        self.signum, self.step, self.run_dir = signum, step, run_dir
        self.exit_code = 128 + signum
        name = signal.Signals(signum).name
        super().__init__(
            f"{name}: stopped at step {step}, checkpoint saved in {run_dir}; "
            f"resume with: {how_to_resume}"
        )


def _holder(lock: Path) -> str:
    try:
        record: dict[str, Any] = json.loads(lock.read_text() or "{}")
    except (OSError, ValueError):
        record = {}
    if not record:
        return "another process"
    since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(record.get("started", 0)))
    return (
        f"process {record.get('pid')} on {record.get('host')} "
        f"({record.get('command')!s}, since {since})"
    )


@contextmanager
def run_lock(run_dir: Path, what: str = "trains") -> Iterator[None]:
    """Hold ``run_dir``'s writer lock for the block, or raise :class:`RunBusy` naming the
    process that holds it. ``run_dir`` is created if needed (the lock lives in it)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = run_dir / LOCK_NAME
    with lock.open("a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunBusy(
                f"{run_dir} is being written by {_holder(lock)}: one process {what} a run "
                "folder at a time; wait for it to finish or stop it"
            ) from None
        try:
            handle.seek(0)
            handle.truncate()
            record = {
                "pid": os.getpid(),
                "host": socket.gethostname(),
                "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
                "started": time.time(),
            }
            handle.write(json.dumps(record))
            handle.flush()
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


class StopSignals:
    """While active (a ``with`` block in the main thread), the first SIGINT or SIGTERM
    sets :attr:`received` instead of stopping the process; a second one raises
    KeyboardInterrupt. Outside the main thread (a Ray worker, a test's thread) signals
    cannot be caught and nothing is installed."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.received is not None:
            raise KeyboardInterrupt(f"{signal.Signals(signum).name} again: stopped at once")
        self.received = signum

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for signum in self.SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()


__all__ = ["LOCK_NAME", "RunBusy", "StopSignals", "TrainingInterrupted", "run_lock"]
