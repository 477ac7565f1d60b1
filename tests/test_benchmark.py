"""The benchmark harness: cells, resume, the report, the Ray executor."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from doctor_rl.cli import app
from doctor_rl.core.files import locked
from doctor_rl.data.validate import DatasetError
from doctor_rl.experiments.benchmark import (
    Cell,
    cell_state,
    check_datasets_on,
    format_table,
    report,
    run_cell,
    run_cells,
)
from doctor_rl.methods import preset
from doctor_rl.train import Trainer

FAST = ["--preset", "tiny", "--seeds", "1", "--episodes", "2", "--num-candidates", "2", "--quiet"]


@pytest.fixture()
def maze_data(minari_root: Path) -> Path:
    runner = CliRunner()
    built = runner.invoke(app, ["data", "build", "maze2d-umaze", "--steps", "2000", "--quiet"])
    assert built.exit_code == 0, built.output
    return minari_root


def test_two_cell_benchmark_and_report(maze_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "bench"
    runner = CliRunner()
    done = runner.invoke(app, ["benchmark", "--methods", "doctor,dt", "--out", str(out), *FAST])
    assert done.exit_code == 0, done.output
    cells = sorted(p.name for p in (out / "cells").glob("*.json"))
    assert cells == ["maze2d-umaze__doctor__s0.json", "maze2d-umaze__dt__s0.json"]
    doctor = json.loads((out / "cells" / cells[0]).read_text())
    assert [c["step"] for c in doctor["checkpoints"]] == [3, 6]  # tiny: a checkpoint every 3
    assert doctor["last"]["step"] == 6
    assert doctor["best"]["normalized_mean"] == max(
        c["normalized_mean"] for c in doctor["checkpoints"]
    )
    assert len(doctor["last"]["returns"]) == 2 and doctor["dataset"]["content_hash"]
    assert doctor["config"]["method"] == "doctor" and doctor["resumed_from_step"] is None
    table = (out / "benchmark.md").read_text()
    assert "| **Sum** |" in table and "best checkpoint" in table
    summary = json.loads((out / "benchmark.json").read_text())
    assert summary["table"]["maze2d-umaze"]["doctor"]["last"]["mean"] == pytest.approx(
        doctor["last"]["normalized_mean"], abs=0.01
    )
    commands = json.loads((out / "commands.json").read_text())["commands"]
    assert len(commands) == 1 and commands[0]["cells"] == 2 and commands[0]["wall_s"] > 0
    # A finished cell is skipped, and `report` rebuilds the table from the JSONs alone.
    (out / "benchmark.md").unlink()
    rebuilt = runner.invoke(app, ["report", str(out)])
    assert rebuilt.exit_code == 0, rebuilt.output
    assert (out / "benchmark.md").read_text() == table
    empty = runner.invoke(app, ["report", str(tmp_path / "nothing")])
    assert empty.exit_code == 2 and "no cell results" in empty.output
    unknown = runner.invoke(app, ["benchmark", "--methods", "ppo", "--out", str(out), *FAST])
    assert (
        unknown.exit_code == 2
        and "--methods must be one of doctor, mtm, dt, dt_check, iql" in unknown.output
    )
    # --dry-run says where each cell stands, from the files alone, and runs nothing.
    plan = runner.invoke(
        app, ["benchmark", "--methods", "doctor,mtm,dt", "--out", str(out), *FAST, "--dry-run"]
    )
    assert plan.exit_code == 0, plan.output
    assert "[1/3] maze2d-umaze__doctor__s0: done" in plan.output
    assert "[2/3] maze2d-umaze__mtm__s0: to do" in plan.output
    assert "2 of 3 cells done, 1 to run" in plan.output
    assert not (out / "runs" / "maze2d-umaze__mtm__s0").exists()


def test_a_cell_killed_mid_run_is_resumed(maze_data: Path, tmp_path: Path) -> None:
    cell = Cell("maze2d-umaze", "doctor", 0, "tiny", episodes=2, num_candidates=2)
    out = tmp_path / "bench"
    Trainer(preset("tiny", seed=0), out / "runs" / cell.name, progress=False).train(until=3)
    result = run_cell(cell, out)
    assert result["resumed_from_step"] == 3 and result["last"]["step"] == 6
    assert result["run_train_wall_s"] > 0  # the run's own training time, kept in the cell
    metrics = (out / "runs" / cell.name / "metrics.csv").read_text().splitlines()
    assert [int(line.split(",")[0]) for line in metrics[1:]] == [1, 2, 3, 4, 5, 6]
    again = run_cell(cell, out)  # finished: read back, not redone
    assert again == result


def test_a_checkpoint_written_by_a_stop_is_resumed_from_not_scored(
    maze_data: Path, tmp_path: Path
) -> None:
    """A cell stopped between two evaluated checkpoints (SIGTERM saves the step it
    stopped at) and resumed is scored at the same steps as one that ran through: E1
    v03's maze2d-umaze s1 would otherwise have had 9 checkpoints, and another
    "mean of the last 3"."""
    cell = Cell("maze2d-umaze", "doctor", 0, "tiny", episodes=2, num_candidates=2)
    out = tmp_path / "bench"
    run_dir = out / "runs" / cell.name
    Trainer(preset("tiny", seed=0), run_dir, progress=False).train(until=4)  # tiny: every 3
    assert (run_dir / "checkpoints" / "step_00000004").is_dir()
    result = run_cell(cell, out)
    assert result["resumed_from_step"] == 4
    assert [c["step"] for c in result["checkpoints"]] == [3, 6]


def test_a_sweep_on_other_data_than_its_finished_cells_is_refused(
    maze_data: Path, tmp_path: Path
) -> None:
    """Rebuilt (or replaced) data must not be averaged with cells trained on the old."""
    out = tmp_path / "bench"
    runner = CliRunner()
    first = runner.invoke(app, ["benchmark", "--methods", "dt", "--out", str(out), *FAST])
    assert first.exit_code == 0, first.output
    rebuilt = runner.invoke(
        app, ["data", "build", "maze2d-umaze", "--steps", "2000", "--seed", "1", "--force"]
    )
    assert rebuilt.exit_code == 0, rebuilt.output
    more = [*FAST[:2], "--seeds", "2", *FAST[4:]]  # seed 1 is to run, on the new data
    refused = runner.invoke(app, ["benchmark", "--methods", "dt", "--out", str(out), *more])
    assert refused.exit_code == 2, refused.output
    assert "differs from the data" in refused.output and "maze2d-umaze__dt__s0" in refused.output
    assert not (out / "runs" / "maze2d-umaze__dt__s1").exists()
    # Cells of one task on two datasets are not averaged by `report` either.
    done = json.loads((out / "cells" / "maze2d-umaze__dt__s0.json").read_text())
    done["cell"]["seed"], done["dataset"]["content_hash"] = 1, "cd" * 32
    (out / "cells" / "maze2d-umaze__dt__s1.json").write_text(json.dumps(done))
    mixed = runner.invoke(app, ["report", str(out)])
    assert mixed.exit_code == 2 and "different datasets" in mixed.output, mixed.output


def test_a_cell_another_sweep_is_running_is_left_for_the_end(
    maze_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Two sweeps into one folder share the work: a cell claimed elsewhere (here by a
    thread holding its lock, as a second process would) is skipped at first, the next
    cell runs, then the claimed one is waited for and run once the claim goes."""
    out = tmp_path / "bench"
    first, second = (Cell("maze2d-umaze", m, 0, "tiny", 2, 2) for m in ("mtm", "dt"))
    claimed, release = threading.Event(), threading.Event()

    def other_sweep() -> None:
        with locked(out / "runs" / first.name):
            claimed.set()
            release.wait(timeout=120)

    holder = threading.Thread(target=other_sweep)
    holder.start()
    assert claimed.wait(timeout=10)
    assert cell_state(first, out) == "running in another process"
    assert cell_state(second, out) == "to do"

    def release_once_second_is_done() -> None:
        deadline = time.monotonic() + 120
        while not (out / "cells" / f"{second.name}.json").exists():
            if time.monotonic() > deadline:
                break
            time.sleep(0.05)
        release.set()

    watcher = threading.Thread(target=release_once_second_is_done)
    watcher.start()
    try:
        results = run_cells([first, second], out, progress=True)
    finally:
        release.set()
        holder.join()
        watcher.join()
    printed = capsys.readouterr().out
    skipped = printed.index("running in another process: left for the end")
    assert printed.index("[2/2] maze2d-umaze__dt__s0") > skipped
    assert printed.index("[1/2] maze2d-umaze__mtm__s0: waiting") > printed.index("[2/2]")
    assert [r["cell"]["method"] for r in results] == ["mtm", "dt"]
    assert cell_state(first, out) == cell_state(second, out) == "done"


def test_a_cell_evaluated_under_another_double_check_is_evaluated_again(
    maze_data: Path, tmp_path: Path
) -> None:
    """A finished Doctor cell from an older version (bf16 double check, no record of
    it) is evaluated again on the next run; its training is not redone."""
    cell = Cell("maze2d-umaze", "doctor", 0, "tiny", episodes=2, num_candidates=2)
    out = tmp_path / "bench"
    result = run_cell(cell, out)
    assert result["double_check"]["bf16"] is False
    path = out / "cells" / f"{cell.name}.json"
    stale = dict(result)
    del stale["double_check"]
    path.write_text(json.dumps(stale))
    evals = out / "runs" / cell.name / "eval"
    for cache in evals.glob("*.json"):
        cache.unlink()
    assert cell_state(cell, out) == "started: 2 checkpoints (last step 6), 0 evaluated"
    again = run_cell(cell, out)
    assert again["double_check"] == result["double_check"]
    assert cell_state(cell, out) == "done"
    assert again["resumed_from_step"] == 6  # the final checkpoint: nothing trained again
    metrics = (out / "runs" / cell.name / "metrics.csv").read_text().splitlines()
    assert [int(line.split(",")[0]) for line in metrics[1:]] == [1, 2, 3, 4, 5, 6]
    assert sorted(c.name for c in evals.glob("*.json")) == [
        "bench_step_00000003_N2_ep2_fp32.json",
        "bench_step_00000006_N2_ep2_fp32.json",
    ]
    assert [c["returns"] for c in again["checkpoints"]] == [
        c["returns"] for c in result["checkpoints"]
    ]


def test_report_sums_and_marks_local_data(tmp_path: Path) -> None:
    def cell(task: str, method: str, seed: int, last: float, best: float) -> dict[str, object]:
        score = {"normalized_mean": last, "step": 2}
        return {
            "cell": {"task": task, "method": method, "seed": seed},
            "checkpoints": [{"normalized_mean": best, "step": 1}, score],
            "last": score,
            "best": {"normalized_mean": best, "step": 1},
            "train_wall_s": 10.0,
            "eval_wall_s": 2.0,
            "dataset": {"content_hash": "ab" * 32, "label": "D4RL-style (local)"},
            "code_version": "abc",
            "machine": {"processor": "x86_64", "cpu_count": 2},
        }

    (tmp_path / "cells").mkdir()
    for i, args in enumerate(
        [
            ("a", "doctor", 0, 10.0, 20.0),
            ("a", "doctor", 1, 30.0, 40.0),
            ("b", "doctor", 0, 5.0, 6.0),
        ]
    ):
        (tmp_path / "cells" / f"{i}.json").write_text(json.dumps(cell(*args)))
    summary = report(tmp_path)
    assert summary["table"]["a"]["doctor"]["last"] == {"mean": 20.0, "std": 10.0}
    text = format_table(summary)
    assert "| a | 20.0 ± 10.0 (2) |" in text and "| **Sum** | 25.0 |" in text
    assert "| **Sum** | 36.0 |" in text  # best: 30 + 6
    assert "| b | 5.0 (1) |" in text  # one seed: no spread to show
    # Rounded once, to what the table shows: 73.354 is 73.4 (by way of 73.35 it read 73.3).
    (tmp_path / "cells" / "3.json").write_text(json.dumps(cell("c", "doctor", 0, 73.354, 73.354)))
    assert "| c | 73.4 (1) |" in format_table(report(tmp_path))
    assert "comparable inside doctor-rl only" in text
    # The learning curve: per checkpoint step, mean and std over the seeds.
    assert summary["table"]["a"]["doctor"]["curve"] == {
        "steps": [1, 2],
        "mean": [30.0, 20.0],
        "std": [10.0, 10.0],
    }
    assert (tmp_path / "benchmark_curves.png").stat().st_size > 0


def _write_cell(path: Path, task: str, method: str, seed: int, last: float, best: float) -> None:
    """A finished cell's JSON with one checkpoint scoring ``last`` (``best`` its best)."""
    point = {"normalized_mean": last, "step": 1}
    cell = {
        "cell": {"task": task, "method": method, "seed": seed},
        "checkpoints": [point],
        "last": point,
        "best": {"normalized_mean": best, "step": 1},
        "train_wall_s": 1.0,
        "eval_wall_s": 1.0,
        "dataset": {"content_hash": "ab" * 32},
        "code_version": "abc",
        "machine": {},
    }
    path.write_text(json.dumps(cell))


def test_report_sums_each_family_apart_in_the_papers_order(tmp_path: Path) -> None:
    """As the paper's tables: Gym locomotion first, then Maze2D, each with its own Sum."""
    (tmp_path / "cells").mkdir()
    for i, (task, score) in enumerate(
        [("maze2d-umaze", 10.0), ("hopper-medium", 40.0), ("walker2d-medium", 2.0)]
    ):
        _write_cell(tmp_path / "cells" / f"{i}.json", task, "doctor", 0, score, score)
    summary = report(tmp_path)
    assert summary["tasks"] == ["hopper-medium", "walker2d-medium", "maze2d-umaze"]
    last = format_table(summary).split("mean of the last 3")[0]  # the first table
    rows = [line.split(" | ")[0].lstrip("| ") for line in last.splitlines() if "| " in line]
    assert rows[1:] == [
        "hopper-medium",
        "walker2d-medium",
        "**Sum, locomotion**",
        "maze2d-umaze",
        "**Sum, maze2d**",
    ]
    assert "| **Sum, locomotion** | 42.0 |" in last and "| **Sum, maze2d** | 10.0 |" in last


def test_report_reads_a_reused_runs_training_time_from_its_summary(tmp_path: Path) -> None:
    """A cell whose invocation only reused a trained run records 0 s of training; the
    table takes the run's own time from its train_summary.json, or says it is unknown."""

    def cell(method: str, run: Path, train_wall: float, seed: int = 0) -> dict[str, object]:
        score = {"normalized_mean": 1.0, "step": 1}
        return {
            "cell": {"task": "a", "method": method, "seed": seed},
            "run": str(run),
            "checkpoints": [score],
            "last": score,
            "best": score,
            "train_wall_s": train_wall,
            "eval_wall_s": 2.0,
            "dataset": {"content_hash": "ab" * 32, "label": "x"},
            "code_version": "abc",
            "machine": {},
        }

    (tmp_path / "cells").mkdir()
    ours = tmp_path / "runs" / "ours"
    ours.mkdir(parents=True)
    (ours / "train_summary.json").write_text(json.dumps({"steps": 5, "wall_s": 123.4}))
    (tmp_path / "cells" / "1.json").write_text(json.dumps(cell("doctor", ours, 0.0)))
    (tmp_path / "cells" / "2.json").write_text(json.dumps(cell("iql", tmp_path / "gone", 0.0)))
    (tmp_path / "cells" / "3.json").write_text(json.dumps(cell("dt", tmp_path / "gone", 50.0)))
    summary = report(tmp_path)
    table = summary["table"]["a"]
    assert table["doctor"]["train_wall_s"] == 123.4
    assert table["iql"]["train_wall_s"] is None
    assert table["dt"]["train_wall_s"] == 50.0
    text = format_table(summary)
    assert "| a | doctor | 123 | 2 |" in text and "| a | iql | – | 2 |" in text
    # Newer cells carry the reused run's time themselves (the run folder may be gone);
    # a mean over fewer seeds than the row has says so.
    recorded = cell("doctor", tmp_path / "gone", 0.0, seed=1) | {"run_train_wall_s": 76.6}
    (tmp_path / "cells" / "4.json").write_text(json.dumps(recorded))
    (tmp_path / "cells" / "5.json").write_text(json.dumps(cell("doctor", tmp_path / "gone", 0, 2)))
    summary = report(tmp_path)
    assert summary["table"]["a"]["doctor"]["train_wall_s"] == 100.0
    assert "| a | doctor | 100 (2 of 3) | 2 |" in format_table(summary)


def test_ray_executor_runs_two_cells(maze_data: Path, tmp_path: Path) -> None:
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install doctor-rl[ray])")
    try:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    except Exception as exc:  # pragma: no cover - depends on the machine
        pytest.skip(f"Ray cannot start here: {exc}")
    try:
        cells = [
            Cell("maze2d-umaze", m, 0, "tiny", 2, 2, {"threads": 1}) for m in ("doctor", "mtm")
        ]
        results = run_cells(cells, tmp_path / "bench", executor="ray", progress=False)
        # The dataset check runs in a Ray task (where the data are) and its refusal
        # reaches the caller as the DatasetError itself.
        finished = tmp_path / "bench" / "cells" / f"{cells[0].name}.json"
        tampered = json.loads(finished.read_text())
        tampered["dataset"]["content_hash"] = "ab" * 32
        finished.write_text(json.dumps(tampered))
        seed_1 = [Cell("maze2d-umaze", "doctor", 1, "tiny", 2, 2, {"threads": 1})]
        with pytest.raises(DatasetError, match="differs from the data"):
            check_datasets_on("ray", seed_1, tmp_path / "bench")
    finally:
        ray.shutdown()
    assert [r["cell"]["method"] for r in results] == ["doctor", "mtm"]
    assert all((tmp_path / "bench" / "cells" / f"{c.name}.json").exists() for c in cells)


def test_compute_table_has_every_row(tmp_path: Path) -> None:
    from doctor_rl.experiments.compute import run_compute

    summary = run_compute(
        tmp_path,
        task="maze2d-umaze",
        preset_name="tiny",
        batch_sizes=[16],
        num_candidates=[4, 1],
        repeats=1,
        warmup=0,
    )
    rows = {(r["method"], r["what"], r.get("batch", r.get("candidates"))) for r in summary["rows"]}
    assert rows == {
        ("doctor", "train step", 16), ("doctor", "train step", 8),
        ("doctor", "inference step", "N = 4"), ("doctor", "inference step", "N = 1"),
        ("mtm", "train step", 16), ("mtm", "train step", 8), ("mtm", "inference step", "–"),
        ("dt", "train step", 16), ("dt", "train step", 8), ("dt", "inference step", "–"),
        ("dt_check", "train step", 16), ("dt_check", "train step", 8),
        ("dt_check", "inference step", "N = 4"), ("dt_check", "inference step", "N = 1"),
    }  # fmt: skip
    assert all(r["mean_ms"] > 0 for r in summary["rows"])
    assert "| doctor | inference step | N = 4 |" in (tmp_path / "compute.md").read_text()
    assert summary["machine"]["cpu_count"] and not list(tmp_path.glob("checkpoints"))


def test_d3rlpy_baselines_train_in_their_own_environment(maze_data: Path, tmp_path: Path) -> None:
    from doctor_rl.external.d3rlpy_adapter import d3rlpy_python

    try:
        d3rlpy_python()
    except FileNotFoundError as exc:
        pytest.skip(str(exc))
    out = tmp_path / "bench"
    for method in ("bc", "iql"):
        result = run_cell(Cell("maze2d-umaze", method, 0, "tiny", episodes=2), out)
        assert [c["step"] for c in result["checkpoints"]] == [3, 6]
        assert len(result["last"]["returns"]) == 2 and result["config"]["method"] == method
        assert result["dataset"]["content_hash"]
    log = (out / "runs" / "maze2d-umaze__iql__s0" / "worker.log").read_text()
    assert "step" in log
    assert not (out / "runs" / "maze2d-umaze__iql__s0" / "data.npz").exists()


def test_a_finished_cell_counts_only_for_its_own_config(maze_data: Path, tmp_path: Path) -> None:
    """A sweep with other settings into a folder of finished cells took them as done;
    now it stops, naming what differs."""
    cell = Cell("maze2d-umaze", "mtm", 0, "tiny", episodes=2, num_candidates=2)
    out = tmp_path / "bench"
    run_cell(cell, out)
    assert cell_state(cell, out) == "done"
    threads = Cell("maze2d-umaze", "mtm", 0, "tiny", 2, 2, {"threads": 1})
    assert cell_state(threads, out) == "done"  # how it runs is not what it computes
    for overrides, field in (
        ({"steps": 9}, "steps"),
        ({"recon_weights": (0.0, 0.0, 1.0)}, "recon_weights"),
    ):
        other = Cell("maze2d-umaze", "mtm", 0, "tiny", 2, 2, overrides)
        with pytest.raises(ValueError, match=rf"another config \({field}: .* there, .* asked"):
            cell_state(other, out)


def test_a_d3rlpy_server_slow_to_exit_is_killed_not_raised(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A sweep was lost when the policy server took longer than close()'s wait to exit
    (TimeoutExpired after every answer was in); now the idle server is killed."""
    import sys

    from doctor_rl.data.normalization import Normalization
    from doctor_rl.external import d3rlpy_adapter

    server = tmp_path / "server.py"  # says ready, takes the stop request, never exits
    server.write_text(
        "import sys, time\n"
        "sys.stdout.write('ready\\n'); sys.stdout.flush()\n"
        "sys.stdin.buffer.read(4)\n"
        "time.sleep(600)\n"
    )
    job = tmp_path / "job.json"
    job.write_text(json.dumps({"act_dim": 2}))
    monkeypatch.setenv("DOCTOR_RL_D3RLPY_PYTHON", sys.executable)
    monkeypatch.setattr(d3rlpy_adapter, "WORKER", server)
    norm = Normalization([0.0], [1.0], 1.0, 0.0, 1.0, 0.5)
    policy = d3rlpy_adapter.D3rlpyPolicy(job, tmp_path / "weights.safetensors", norm)
    policy.close(timeout=0.5)
    assert policy.process.poll() is not None  # gone, and close() did not raise


def test_report_sums_every_method_over_the_same_cells_when_seeds_differ(tmp_path: Path) -> None:
    """A table in progress: DT lacks walker2d-medium and has one hopper seed of Doctor's
    two. The plain sum leaves DT out; the matched sum compares hopper-medium seed 0 only."""
    (tmp_path / "cells").mkdir()
    rows = [
        ("hopper-medium", "doctor", 0, 40.0),
        ("hopper-medium", "doctor", 1, 80.0),
        ("hopper-medium", "dt", 0, 60.0),
        ("walker2d-medium", "doctor", 0, 7.0),
        ("maze2d-umaze", "doctor", 0, 3.0),
        ("maze2d-umaze", "dt", 0, 5.0),
    ]
    for i, (task, method, seed, score) in enumerate(rows):
        _write_cell(tmp_path / "cells" / f"{i}.json", task, method, seed, score, score + 1)
    text = format_table(report(tmp_path))
    last, best = text.split("best checkpoint")
    assert "| **Sum, locomotion** | 67.0 | – |" in last  # 60 (two seeds) + 7
    assert "| **Matched sum, locomotion** | 40.0 | 60.0 |" in last
    assert "| **Matched sum, locomotion** | 41.0 | 61.0 |" in best
    assert "Matched sum, locomotion: hopper-medium (seeds 0)." in text
    assert "Matched sum, maze2d" not in text  # both methods have the same cells there


def test_eval_every_sets_the_evaluated_checkpoints_and_the_report_labels_three_scores(
    maze_data: Path, tmp_path: Path
) -> None:
    """E1 v03's protocol (issue 39 item 5): checkpoints evaluated every --eval-every
    steps; the report gives the last checkpoint, the mean of the last 3 evaluated and
    the best, each labelled."""
    out = tmp_path / "bench"
    args = ["benchmark", "--methods", "dt", "--out", str(out), "--eval-every", "2", *FAST]
    done = CliRunner().invoke(app, args)
    assert done.exit_code == 0, done.output
    cell = json.loads((out / "cells" / "maze2d-umaze__dt__s0.json").read_text())
    assert [c["step"] for c in cell["checkpoints"]] == [2, 4, 6]
    assert cell["cell"]["eval_every"] == 2 and cell["config"]["runtime"]["checkpoint_every"] == 2
    summary = json.loads((out / "benchmark.json").read_text())
    entry = summary["table"]["maze2d-umaze"]["dt"]
    mean3 = sum(c["normalized_mean"] for c in cell["checkpoints"]) / 3
    assert entry["last3"]["mean"] == pytest.approx(mean3)
    assert entry["last"]["mean"] == pytest.approx(cell["last"]["normalized_mean"])
    table = (out / "benchmark.md").read_text()
    for title in ("last checkpoint", "mean of the last 3 evaluated", "best checkpoint (picked"):
        assert f"Normalised score, {title}" in table, table
    assert "2 episodes per checkpoint" in table


def test_the_report_lists_the_cells_a_recorded_sweep_has_still_to_run(tmp_path: Path) -> None:
    """A sweep spanning sessions: the report says which planned cells have no result."""
    (tmp_path / "cells").mkdir()
    _write_cell(tmp_path / "cells" / "hopper-medium__dt__s0.json", "hopper-medium", "dt", 0, 5, 5)
    planned = ["hopper-medium__dt__s0", "hopper-medium__dt__s1", "maze2d-umaze__mtm__s0"]
    command = {"id": "1", "command": "doctor-rl benchmark …", "wall_s": None, "cells": 3}
    (tmp_path / "commands.json").write_text(
        json.dumps({"commands": [command | {"planned": planned}]})
    )
    summary = report(tmp_path)
    assert summary["missing"] == ["hopper-medium__dt__s1", "maze2d-umaze__mtm__s0"]
    assert "Missing: 2 cells a recorded command or plan.json planned have no result" in (
        format_table(summary)
    )
    (tmp_path / "commands.json").write_text(json.dumps({"commands": [command]}))  # before 0.4
    assert report(tmp_path)["missing"] == []


def test_a_dry_run_writes_the_plan_the_report_lists_missing_cells_from(tmp_path: Path) -> None:
    """A sweep whose full command has not run yet (its data not built on this machine):
    ``--dry-run --write-plan`` records every cell, and the report lists those without a
    result, not only the cells of the commands that ran."""
    out = tmp_path / "bench"
    args = ["benchmark", "--methods", "mtm,dt", "--out", str(out), *FAST, "--seeds", "2"]
    refused = CliRunner().invoke(app, [*args, "--write-plan"])
    assert refused.exit_code == 2 and "--write-plan goes with --dry-run" in refused.output
    assert not (out / "plan.json").exists()
    planned = CliRunner().invoke(app, [*args, "--dry-run", "--write-plan"])
    assert planned.exit_code == 0, planned.output
    plan = json.loads((out / "plan.json").read_text())
    assert plan["planned"] == [
        "maze2d-umaze__mtm__s0",
        "maze2d-umaze__dt__s0",
        "maze2d-umaze__mtm__s1",
        "maze2d-umaze__dt__s1",
    ]
    assert plan["command"].startswith("doctor-rl ")  # sys.argv: pytest's under CliRunner
    assert not (out / "runs").exists()  # nothing ran
    (out / "cells").mkdir(parents=True)
    _write_cell(out / "cells" / "maze2d-umaze__dt__s0.json", "maze2d-umaze", "dt", 0, 5, 5)
    summary = report(out)
    assert summary["missing"] == [
        "maze2d-umaze__mtm__s0",
        "maze2d-umaze__mtm__s1",
        "maze2d-umaze__dt__s1",
    ]
