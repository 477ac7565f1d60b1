"""Atomic writes: a temporary name beside the target, then a rename, so a reader never
sees a half-written file."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def write_text_atomic(path: Path, text: str) -> None:
    # The temporary name carries the process id: two processes writing the same target
    # (two sweeps into one folder) must not rename each other's half-written file away.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_json(path: Path, payload: dict[str, Any]) -> None:
    write_text_atomic(path, json.dumps(payload, indent=2) + "\n")
