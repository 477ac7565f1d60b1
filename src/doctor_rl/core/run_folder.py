"""What a run folder says of its training data (``dataset.json``), and the checks that
tie it to the run's config before a checkpoint is used.

A run folder is user input: it can be copied, edited or damaged. ``config.json`` names
the task (and so the environment an evaluation builds); ``dataset.json`` names the data
the weights were trained on. A run whose task was edited to another of the same sizes
would load, act and be scored on the wrong task without a word: the two records must
agree, and a recorded build's content hash must belong to the task the config names.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from doctor_rl.core.records import RecordError, read_json_object
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.recorded import RECORDED_BUILDS

_SHA256 = re.compile(r"[0-9a-f]{64}")


def dataset_record(dataset: EpisodeDataset, spec: str) -> dict[str, Any]:
    """What a run folder's ``dataset.json`` says of its training data."""
    return {
        "spec": spec,
        "source": dataset.source,
        "content_hash": dataset.content_hash(),
        "return_stats": dataset.return_stats(),
        "label": dataset.metadata.get("doctor_rl", {}).get("label"),
    }


def read_dataset_record(run_dir: Path) -> dict[str, Any]:
    """``run_dir/dataset.json``, with its ``spec`` and ``content_hash`` checked."""
    path = run_dir / "dataset.json"
    record = read_json_object(path)
    if not isinstance(record.get("spec"), str) or not record["spec"]:
        raise RecordError(f"{path}: spec must be the dataset spec the run trained on, a string")
    content_hash = record.get("content_hash")
    if not isinstance(content_hash, str) or not _SHA256.fullmatch(content_hash):
        raise RecordError(
            f"{path}: content_hash must be a sha256 of 64 lowercase hex digits, "
            f"got {content_hash!r}"
        )
    return record


def check_run_task(run_dir: Path, task: str, dataset: str | None, record: dict[str, Any]) -> None:
    """Refuse a run whose ``config.json`` and ``dataset.json`` disagree on what it was
    trained on, or whose data is a recorded build of another task."""
    spec = dataset or task
    if record["spec"] != spec:
        raise RecordError(
            f"{run_dir}: config.json says the run trained on {spec!r} (task {task}), "
            f"dataset.json says {record['spec']!r}; one of them was edited or the folder "
            "mixes two runs"
        )
    for build in RECORDED_BUILDS:
        if build.content_hash == record["content_hash"] and build.task != task:
            raise RecordError(
                f"{run_dir}: trained on the recorded {build.task} dataset "
                f"(sha256 {build.content_hash[:12]}…), but config.json names task {task}"
            )
