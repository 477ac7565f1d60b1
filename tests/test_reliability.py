"""Faults users meet, each losing nothing (issue 40 items 4–6): two writers on one run
folder, two sweeps on one ``--out``, Ctrl-C / SIGTERM during training, and a disk that
fills during a checkpoint save, a dataset build or a cell write."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from typer.testing import CliRunner

from doctor_rl.agent import load
from doctor_rl.cli import app
from doctor_rl.core import checkpoint, files
from doctor_rl.core.run_guard import LOCK_NAME, RunBusy, run_lock
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.loaders import load as load_dataset
from doctor_rl.methods import preset
from doctor_rl.train import Trainer

CLI = [sys.executable, "-m", "doctor_rl.cli"]


@pytest.fixture()
def maze_data(minari_root: Path) -> Path:
    built = CliRunner().invoke(app, ["data", "build", "maze2d-umaze", "--steps", "2000", "--quiet"])
    assert built.exit_code == 0, built.output
    return minari_root


def _weights(run: Path, step: int) -> dict[str, torch.Tensor]:
    folder = run / "checkpoints" / f"step_{step:08d}"
    return load_file(str(folder / "weights.safetensors")) | load_file(
        str(folder / "optimizer.safetensors")
    )


def _holder(run: Path) -> subprocess.Popen[str]:
    """A process holding ``run``'s writer lock until it is killed."""
    code = (
        "import sys, time; from pathlib import Path; from doctor_rl.core.run_guard import run_lock\n"
        f"with run_lock(Path({str(run)!r})):\n    print('held', flush=True); time.sleep(600)"
    )
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None and child.stdout.readline().strip() == "held"
    return child


# ---------------------------------------------------------------- two writers


def test_a_run_folder_has_one_writer_and_a_killed_ones_lock_is_taken_over(
    maze_data: Path, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    train = ["train", "--task", "maze2d-umaze", "--preset", "tiny", "--out", str(run), "--quiet"]
    child = _holder(run)
    try:
        for args in (train, [*train, "--resume"]):
            refused = CliRunner().invoke(app, args)
            assert refused.exit_code == 2, refused.output
            line = refused.output.strip()
            assert "\n" not in line and f"is being written by process {child.pid}" in line, line
            assert "-c" in line  # the holder's command
        assert not (run / "checkpoints").exists()
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    # The kernel dropped the killed holder's lock: the file is left, the lock is free.
    assert (run / LOCK_NAME).exists()
    done = CliRunner().invoke(app, train)
    assert done.exit_code == 0, done.output
    assert (run / "checkpoints" / "step_00000006").is_dir()


def test_a_second_writer_in_the_same_process_is_refused(tmp_path: Path) -> None:
    busy = pytest.raises(RunBusy, match="is being written by process")
    with run_lock(tmp_path / "run"), busy, run_lock(tmp_path / "run"):
        pass
    with run_lock(tmp_path / "run"):  # released
        pass


def test_finetune_refuses_an_out_another_process_writes(maze_data: Path, tmp_path: Path) -> None:
    offline = tmp_path / "offline"
    Trainer(preset("tiny"), offline, progress=False).train()
    out = tmp_path / "tuned"
    child = _holder(out)
    try:
        refused = CliRunner().invoke(
            app, ["finetune", str(offline), "--out", str(out), "--env-steps", "10", "--quiet"]
        )
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    assert refused.exit_code == 2 and f"process {child.pid}" in refused.output, refused.output


def test_two_sweeps_sharing_one_out_run_each_cell_once(maze_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "bench"
    args = [*CLI, "benchmark", "--methods", "mtm,dt", "--out", str(out), "--preset", "tiny"]
    args += ["--seeds", "1", "--episodes", "2", "--num-candidates", "2", "--quiet"]
    sweeps = [subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)]
    time.sleep(0.5)
    sweeps.append(subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    outputs = [sweep.communicate(timeout=600) for sweep in sweeps]
    for sweep, (stdout, stderr) in zip(sweeps, outputs, strict=True):
        assert sweep.returncode == 0, stderr
        assert "| **Sum** |" in stdout or "mtm" in stdout, stdout
    for method in ("mtm", "dt"):
        name = f"maze2d-umaze__{method}__s0"
        rows = (out / "runs" / name / "metrics.csv").read_text().splitlines()[1:]
        assert [int(r.split(",")[0]) for r in rows] == [1, 2, 3, 4, 5, 6]  # trained once
        cell = json.loads((out / "cells" / f"{name}.json").read_text())
        assert cell["resumed_from_step"] is None


# ---------------------------------------------------------------- Ctrl-C, SIGTERM


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_checkpoints_the_current_step_and_resume_is_bit_identical(
    maze_data: Path, tmp_path: Path, signum: int
) -> None:
    steps = 20  # tiny: a checkpoint every 3 steps, a metrics row every step
    base = ["train", "--task", "maze2d-umaze", "--preset", "tiny", "--steps", str(steps)]
    base += ["--threads", "1", "--quiet"]
    run = tmp_path / "stopped"
    child = subprocess.Popen([*CLI, *base, "--out", str(run)], stderr=subprocess.PIPE, text=True)
    metrics = run / "metrics.csv"
    deadline = time.time() + 300
    while time.time() < deadline and (
        not metrics.exists() or len(metrics.read_text().splitlines()) < 3
    ):
        time.sleep(0.05)
    child.send_signal(signum)
    _, stderr = child.communicate(timeout=300)
    assert child.returncode == 128 + signum, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("interrupted: "), stderr
    stopped = int(lines[0].split("stopped at step ")[1].split(",")[0])
    assert 0 < stopped < steps, lines
    assert f"doctor-rl train --resume --out {run}" in lines[0]
    assert (run / "checkpoints" / "LATEST").read_text().strip() == f"step_{stopped:08d}"
    if signum == signal.SIGTERM:
        return  # the resume is the same as after SIGINT; checked once
    resumed = subprocess.run([*CLI, *base, "--out", str(run), "--resume"], capture_output=True)
    assert resumed.returncode == 0, resumed.stderr
    straight = tmp_path / "straight"
    done = subprocess.run([*CLI, *base, "--out", str(straight)], capture_output=True)
    assert done.returncode == 0, done.stderr
    a, b = _weights(straight, steps), _weights(run, steps)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    rows = [r.split(",")[:7] for r in metrics.read_text().splitlines()]
    assert rows == [r.split(",")[:7] for r in (straight / "metrics.csv").read_text().splitlines()]


# ---------------------------------------------------------------- disk full


def _no_space(*args: object, **kwargs: object) -> None:
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_checkpoint_save_on_a_full_disk_keeps_the_last_one(
    tiny_maze: EpisodeDataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = tmp_path / "run"
    Trainer(preset("tiny"), run, dataset=tiny_maze, progress=False).train(until=3)
    calls = {"n": 0}
    real = checkpoint.save_file

    def fills_up(tensors: dict, path: str) -> None:  # safetensors' own words for ENOSPC
        calls["n"] += 1
        real(tensors, path)
        if calls["n"] == 2:
            raise RuntimeError(
                "Error while serializing: IoError(No space left on device (os error 28))"
            )

    monkeypatch.setattr(checkpoint, "save_file", fills_up)
    trainer = Trainer(preset("tiny"), run, dataset=tiny_maze, progress=False)
    with pytest.raises(files.DiskFull, match="no space left on device while writing checkpoint"):
        trainer.train(resume=True)
    assert (run / "checkpoints" / "LATEST").read_text().strip() == "step_00000003"
    assert not list((run / "checkpoints").glob(".step_*"))  # nothing that looks complete
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["LATEST", "step_00000003"]
    load(run)  # the previous checkpoint loads


def test_a_json_write_on_a_full_disk_keeps_the_old_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "cell.json"
    files.write_json(path, {"old": 1})
    monkeypatch.setattr(files.os, "replace", _no_space)
    with pytest.raises(files.DiskFull, match=r"cell\.json is as it was"):
        files.write_json(path, {"new": 2})
    assert json.loads(path.read_text()) == {"old": 1}
    assert list(tmp_path.iterdir()) == [path]


def test_a_dataset_build_on_a_full_disk_leaves_nothing_and_says_so(
    maze_data: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import h5py

    before = load_dataset("maze2d-umaze", task="maze2d-umaze").content_hash()

    def fails(*args: object, **kwargs: object) -> None:
        raise OSError(
            "Can't write data (file write failed: errno = 28, error message = "
            "'No space left on device')"
        )

    monkeypatch.setattr(h5py.File, "create_dataset", fails, raising=False)
    monkeypatch.setattr(h5py.Group, "create_dataset", fails)
    # --native builds in this process (a portable build runs in a child, out of reach
    # of the patch; the real-disk test below covers that path).
    build = ["data", "build", "maze2d-umaze", "--steps", "2000", "--seed", "3", "--force"]
    result = CliRunner().invoke(app, [*build, "--native"])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.startswith("error")]
    assert len(lines) == 1 and "no space left on device" in lines[0], result.output
    assert "the dataset already at" in lines[0]
    staging = [p for p in maze_data.parent.iterdir() if "staging" in p.name]
    assert staging == [] or not any(staging[0].iterdir())
    assert load_dataset("maze2d-umaze", task="maze2d-umaze").content_hash() == before


def test_a_run_on_a_real_full_tmpfs_keeps_a_loadable_checkpoint(
    maze_data: Path, tmp_path: Path
) -> None:
    """A real full disk: a 3 MiB tmpfs in a private mount namespace (``unshare``); a
    tiny run's checkpoint is 1.1 MB and it keeps 3, so the third save fills it."""
    if shutil.which("unshare") is None:
        pytest.skip("no unshare(1) to mount a private tmpfs")
    mount = tmp_path / "small"
    mount.mkdir()
    probe = subprocess.run(
        ["unshare", "-rm", "sh", "-c", f"mount -t tmpfs -o size=64k tmpfs {mount}"],
        capture_output=True,
        text=True,
    )
    if probe.returncode != 0:
        pytest.skip(f"this machine does not allow mounting a tmpfs: {probe.stderr.strip()}")
    run = mount / "run"
    check = (
        "import json, sys; from pathlib import Path; from doctor_rl.agent import load\n"
        f"run = Path({str(run)!r}); cp = run / 'checkpoints'\n"
        "names = sorted(p.name for p in cp.iterdir()) if cp.exists() else []\n"
        "latest = (cp / 'LATEST').read_text().strip() if (cp / 'LATEST').exists() else None\n"
        "loaded = bool(latest) and load(run) is not None\n"
        "print(json.dumps({'names': names, 'latest': latest, 'loaded': loaded}))"
    )
    train = [*CLI, "train", "--task", "maze2d-umaze", "--preset", "tiny", "--steps", "30"]
    train = [*train, "--out", str(run), "--quiet"]
    script = (
        f"mount -t tmpfs -o size=3m tmpfs {mount} && {{ {' '.join(train)} 2>{tmp_path}/err; "
        f'echo $? > {tmp_path}/rc; {sys.executable} -c "{check}" > {tmp_path}/state; }}'
    )
    subprocess.run(["unshare", "-rm", "sh", "-c", script], check=True, env=os.environ)
    rc = int((tmp_path / "rc").read_text())
    err = (tmp_path / "err").read_text().strip().splitlines()
    state = json.loads((tmp_path / "state").read_text())
    assert rc == 2, err
    assert len(err) == 1 and "no space left on device" in err[0], err
    assert not any(name.startswith(".step_") for name in state["names"]), state
    assert state["latest"] is not None and state["loaded"], state


def test_a_log_line_cut_short_by_a_full_disk_is_dropped_on_resume(tmp_path: Path) -> None:
    log = tmp_path / "metrics.csv"
    # the run checkpointed at 3, then logged on to step 12; "13,0.2,0.1" was cut after "1"
    rows = "".join(f"{step},0.5,0.1\n" for step in range(1, 13))
    log.write_text("step,loss,lr\n" + rows + "1")
    files.truncate_csv(log, "step", 3)
    assert log.read_text().splitlines() == ["step,loss,lr", "1,0.5,0.1", "2,0.5,0.1", "3,0.5,0.1"]
