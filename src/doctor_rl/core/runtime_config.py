"""How a run is executed, saved and logged (``TrainConfig.runtime``), apart from what it
learns; re-exported by :mod:`doctor_rl.config`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from doctor_rl.core.records import COUNT_MAX

THREADS_MAX = 1024  # as --threads (doctor_rl.cli.options)


@dataclass
class RuntimeConfig:
    """How a run is executed, saved and logged, apart from what it learns. ``threads``,
    ``keep_checkpoints``, ``log_every`` and ``tensorboard`` may change when a run is
    resumed; ``device`` and ``bf16`` change the arithmetic, and ``checkpoint_every``
    where a resume can start, so those stay as the run began."""

    device: str = "cpu"  # torch device; bit-identical resume is only promised on CPU
    threads: int | None = None  # torch threads; None: torch's default
    bf16: bool = True  # bf16 autocast on CPU (1.5–2× faster at width 512 here)
    checkpoint_every: int = 1000  # steps between checkpoints (and one at the end)
    # Newest checkpoints a run keeps (older ones are deleted as new ones are saved);
    # 0 keeps every one (the benchmark does: it evaluates each for its learning curves).
    keep_checkpoints: int = 3
    log_every: int = 50  # steps between CSV / TensorBoard rows
    tensorboard: bool = False  # also write TensorBoard logs (needs the tensorboard extra)

    def __post_init__(self) -> None:
        for name in ("checkpoint_every", "log_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= COUNT_MAX:
                raise ValueError(
                    f"runtime.{name} must be a positive integer ≤ {COUNT_MAX}, got {value!r}"
                )
        keep = self.keep_checkpoints
        if isinstance(keep, bool) or not isinstance(keep, int) or not 0 <= keep <= COUNT_MAX:
            raise ValueError(
                "runtime.keep_checkpoints must be 0 (keep all) or a positive integer "
                f"≤ {COUNT_MAX}, got {keep!r}"
            )
        threads = self.threads
        if threads is not None and (
            isinstance(threads, bool)
            or not isinstance(threads, int)
            or not 1 <= threads <= THREADS_MAX
        ):
            raise ValueError(
                f"runtime.threads must be a positive integer ≤ {THREADS_MAX} or None, "
                f"got {threads!r}"
            )
        if not isinstance(self.device, str) or not self.device.strip():
            raise ValueError(f"runtime.device must be a torch device name, got {self.device!r}")


RUNTIME_FIELDS = tuple(f.name for f in dataclasses.fields(RuntimeConfig))
RESUME_MAY_CHANGE = ("threads", "keep_checkpoints", "log_every", "tensorboard")
