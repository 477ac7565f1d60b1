"""E2 over seeds run apart: ``alignment --first-seed`` and ``alignment-merge``."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from doctor_rl.cli import app

ALIGN = [
    "experiment",
    "alignment",
    "--task",
    "maze2d-umaze",
    "--methods",
    "doctor,dt",
    "--preset",
    "tiny",
    "--targets",
    "2,30",
    "--episodes",
    "2",
    "--num-candidates",
    "2",
    "--quiet",
]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One run over seeds 0 and 1, and the same seeds run apart (seed 1 by --first-seed)."""
    root = tmp_path_factory.mktemp("e2")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MINARI_DATASETS_PATH", str(root / "minari"))
        runner = CliRunner()
        built = runner.invoke(app, ["data", "build", "maze2d-umaze", "--steps", "2000", "--quiet"])
        assert built.exit_code == 0, built.output
        for name, seeds in {"both": ["--seeds", "2"], "s0": ["--seeds", "1"]}.items():
            result = runner.invoke(app, [*ALIGN, *seeds, "--out", str(root / name)])
            assert result.exit_code == 0, result.output
        result = runner.invoke(
            app, [*ALIGN, "--seeds", "1", "--first-seed", "1", "--out", str(root / "s1")]
        )
        assert result.exit_code == 0, result.output
    return {name: root / name / "alignment.json" for name in ("both", "s0", "s1")}


def test_first_seed_runs_that_seed(runs: dict[str, Path]) -> None:
    both, s1 = (json.loads(runs[name].read_text()) for name in ("both", "s1"))
    assert s1["seeds"] == [1]
    assert {r["seed"] for r in s1["records"]} == {1}
    assert (runs["s1"].parent / "runs" / "doctor-top0-s1").is_dir()
    assert s1["records"] == [r for r in both["records"] if r["seed"] == 1]


def test_merging_seeds_run_apart_equals_one_run_over_them(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "merged"
    result = CliRunner().invoke(
        app, ["experiment", "alignment-merge", str(runs["s1"]), str(runs["s0"]), "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    merged, both = (json.loads(p.read_text()) for p in (out / "alignment.json", runs["both"]))
    assert merged["seeds"] == [0, 1]
    assert sorted(merged["records"], key=json.dumps) == sorted(both["records"], key=json.dumps)
    by_key = {(g["method"], g["num_candidates"]): g for g in both["groups"]}
    for group in merged["groups"]:
        one = by_key[(group["method"], group["num_candidates"])]
        assert group["achieved_mean"] == pytest.approx(one["achieved_mean"])
        assert group["achieved_std"] == pytest.approx(one["achieved_std"])
        assert group["metrics"] == pytest.approx(one["metrics"], nan_ok=True)
        for field, value in one["value_check"].items():
            assert group["value_check"][field] == pytest.approx(value)
    assert [m["seeds"] for m in merged["merged_from"]] == [[1], [0]]
    assert (out / "alignment.png").read_bytes()[:4] == b"\x89PNG"
    assert "seeds [0, 1]" in (out / "alignment.md").read_text()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s, "seed 0 is in both"),
        (lambda s: {**s, "seeds": [5], "discount": 0.99}, "field 'discount' is 0.99"),
        (lambda s: {**s, "seeds": [5], "episodes": 3}, "field 'episodes' is 3"),
        (lambda s: {k: v for k, v in s.items() if k != "records"}, "field 'records' is missing"),
    ],
)
def test_merge_refuses_runs_that_do_not_belong_together(
    runs: dict[str, Path],
    tmp_path: Path,
    edit: Callable[[dict[str, Any]], dict[str, Any]],
    message: str,
) -> None:
    other = tmp_path / "other.json"
    other.write_text(json.dumps(edit(json.loads(runs["s0"].read_text()))))
    out = tmp_path / "merged"
    result = CliRunner().invoke(
        app, ["experiment", "alignment-merge", str(runs["s0"]), str(other), "--out", str(out)]
    )
    assert result.exit_code == 2
    assert result.output.startswith("error: ") and message in result.output, result.output
    assert not out.exists()


def test_the_literature_grid_and_radt_error_survive_a_merge(tmp_path: Path) -> None:
    """``--grid literature``: RADT's 7 percentile targets and the 1.0–3.0 × best band,
    and RADT's error per seed recomputed from the records; seeds run apart and merged
    give the same numbers. A grid with --targets, or an unknown grid, is refused."""
    from doctor_rl.data.loaders import load
    from doctor_rl.experiments.metrics import literature_grid, literature_metrics
    from doctor_rl.tasks import get_task

    literature = [*ALIGN[:4], "--methods", "dt", "--preset", "tiny", "--grid", "literature"]
    literature += ["--episodes", "1", "--quiet"]
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
        runner = CliRunner()
        built = runner.invoke(app, ["data", "build", "maze2d-umaze", "--steps", "2000", "--quiet"])
        assert built.exit_code == 0, built.output
        for name, seeds in {"both": ["2", "0"], "s0": ["1", "0"], "s1": ["1", "1"]}.items():
            args = [*literature, "--seeds", seeds[0], "--first-seed", seeds[1]]
            result = runner.invoke(app, [*args, "--out", str(tmp_path / name)])
            assert result.exit_code == 0, result.output
        returns = load("maze2d-umaze").episode_returns(1.0)
        for bad, message in (
            (["--targets", "1,2"], "--grid literature sets the targets itself"),
            (["--grid", "log"], "--grid must be one of linear, literature"),
        ):
            result = runner.invoke(app, [*literature, *bad, "--out", str(tmp_path / "bad")])
            assert result.exit_code == 2 and message in result.output, result.output
    both = json.loads((tmp_path / "both" / "alignment.json").read_text())
    (group,) = both["groups"]
    targets, kinds = literature_grid(returns)
    assert group["targets"] == pytest.approx(targets) and group["target_kinds"] == kinds
    assert kinds.count("percentile") == 7 and kinds.count("band") == 5
    assert targets[7:] == pytest.approx([f * float(returns.max()) for f in (1, 1.5, 2, 2.5, 3)])
    achieved = [
        [
            next(r["return"] for r in both["records"] if r["seed"] == s and r["target"] == t)
            for t in group["targets"]
        ]
        for s in (0, 1)
    ]
    reference = get_task("maze2d-umaze").reference("d4rl")
    expected = literature_metrics(
        kinds, group["targets"], achieved, reference.min_score, reference.max_score
    )
    assert group["literature"].keys() == expected.keys()
    for key, value in expected.items():
        assert group["literature"][key] == pytest.approx(value), key
    assert "RADT error inside" in (tmp_path / "both" / "alignment.md").read_text()
    out = tmp_path / "merged"
    paths = [str(tmp_path / s / "alignment.json") for s in ("s1", "s0")]
    result = CliRunner().invoke(app, ["experiment", "alignment-merge", *paths, "--out", str(out)])
    assert result.exit_code == 0, result.output
    (merged,) = json.loads((out / "alignment.json").read_text())["groups"]
    for key, value in group["literature"].items():
        assert merged["literature"][key] == pytest.approx(value), key


def test_the_plots_follow_the_groups_not_a_method_name(tmp_path: Path) -> None:
    """The N plot (E4) is drawn for whichever method was evaluated at several N, and the
    main plot labels a method with its N when it had candidates (issue 41 item 1)."""
    from doctor_rl.experiments.alignment import plot_alignment

    def group(method: str, n: int) -> dict[str, Any]:
        return {
            "method": method,
            "num_candidates": n,
            "remove_top": 0.0,
            "targets": [1.0, 2.0],
            "achieved_mean": [1.0, 1.5],
            "achieved_std": [0.1, 0.1],
            "data_max": 2.0,
        }

    summary = {"remove_top": [0.0], "task": "maze2d-umaze", "discount": 1.0, "seeds": [0]}
    summary |= {"base_dataset_hash": "0" * 64, "code_version": "test"}
    plot_alignment({**summary, "groups": [group("dt_check", 2), group("dt_check", 8)]}, tmp_path)
    assert (tmp_path / "alignment.png").is_file() and (tmp_path / "alignment_N.png").is_file()
    other = tmp_path / "one_n"
    other.mkdir()
    plot_alignment({**summary, "groups": [group("doctor", 8), group("dt", 1)]}, other)
    assert (other / "alignment.png").is_file() and not (other / "alignment_N.png").exists()
