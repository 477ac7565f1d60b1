"""The torch device a run or an agent asks for, checked before anything is built; and
torch's CPU thread count for a stretch of work."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch


def torch_device(name: str | torch.device, where: str = "device") -> torch.device:
    """``name`` as a torch device this machine has; a ValueError that names it otherwise
    (torch would fail later, deep inside ``.to()``, with an assertion)."""
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        raise ValueError(
            f"{where} {name!r} is not a torch device (e.g. cpu, cuda, cuda:1)"
        ) from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(
                f"{where} {name!r}: this torch ({torch.__version__}) sees no CUDA GPU "
                "(torch.cuda.is_available() is False)"
            )
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ValueError(
                f"{where} {name!r}: there are {torch.cuda.device_count()} CUDA devices"
            )
    elif device.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"{where} {name!r}: this torch sees no MPS device")
    return device


@contextlib.contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """torch at ``threads`` CPU threads inside, the caller's count again after (float
    results depend on the count: a reduction splits its work by thread)."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)
