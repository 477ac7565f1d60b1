"""``doctor-rl benchmark`` and ``report`` (E1), ``baselines setup-d3rlpy``, ``tasks``."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from doctor_rl.cli._common import (
    MaskRatiosOpt,
    ReconWeightsOpt,
    ReturnTokenOpt,
    ThreadsOpt,
    _clean_errors,
    app,
    baselines_app,
    masking_overrides,
    token_overrides,
)


@app.command("benchmark")
@_clean_errors
def benchmark_command(
    tasks: Annotated[str, typer.Option(help="Comma-separated task names.")] = "maze2d-umaze",
    methods: Annotated[
        str, typer.Option(help="Comma-separated registered methods (`doctor-rl methods`).")
    ] = "doctor,mtm,dt",
    seeds: Annotated[int, typer.Option(help="Seeds 0..S-1 per (task, method).")] = 3,
    preset_name: Annotated[str, typer.Option("--preset")] = "cpu",
    out: Annotated[str, typer.Option(help="Output folder (cells, runs, table).")] = "results/bench",
    episodes: Annotated[int, typer.Option(help="Evaluation episodes per checkpoint.")] = 10,
    num_candidates: Annotated[int, typer.Option(help="Doctor's N at evaluation.")] = 64,
    steps: Annotated[int | None, typer.Option(help="Override the preset's step count.")] = None,
    eval_every: Annotated[
        int | None,
        typer.Option(
            help="Steps between evaluated checkpoints (E1 v03: 2500); default: the preset's "
            "checkpoint interval."
        ),
    ] = None,
    executor: Annotated[str, typer.Option(help="local (sequential) or ray.")] = "local",
    address: Annotated[
        str | None, typer.Option(help="Ray cluster address (default: start a local one).")
    ] = None,
    threads: ThreadsOpt = None,
    device: Annotated[str | None, typer.Option(help="torch device of the cells.")] = None,
    mask_ratios: MaskRatiosOpt = None,
    recon_weights: ReconWeightsOpt = None,
    return_token: ReturnTokenOpt = None,
    quiet: Annotated[bool, typer.Option("--quiet")] = False,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="List the cells and where each stands; run none.")
    ] = False,
    write_plan: Annotated[
        bool,
        typer.Option(
            "--write-plan",
            help="With --dry-run: write the cells to OUT/plan.json, so that `doctor-rl "
            "report` lists every planned cell without a result (a sweep that spans sessions).",
        ),
    ] = False,
) -> None:
    """Train and evaluate every (task, method, seed) cell; write cells/*.json and the table."""

    from doctor_rl.experiments.benchmark import cell_state, format_table, plan_cells, run_benchmark
    from doctor_rl.experiments.benchmark.report import write_plan_file

    overrides: dict[str, Any] = masking_overrides(mask_ratios, recon_weights)
    overrides.update(token_overrides(return_token))
    for key, value in (("steps", steps), ("threads", threads), ("device", device)):
        if value is not None:
            overrides[key] = value
    if executor not in ("local", "ray"):
        raise ValueError(f"--executor must be local or ray, got {executor!r}")
    task_list = [t.strip() for t in tasks.split(",") if t.strip()]
    method_list = [m.strip() for m in methods.split(",") if m.strip()]
    command = "doctor-rl " + " ".join(sys.argv[1:])
    if write_plan and not dry_run:
        raise ValueError("--write-plan goes with --dry-run (a run records its cells itself)")
    if dry_run:
        cells = plan_cells(
            task_list,
            method_list,
            list(range(seeds)),
            preset=preset_name,
            episodes=episodes,
            num_candidates=num_candidates,
            overrides=overrides,
            eval_every=eval_every,
        )
        states = [cell_state(cell, Path(out)) for cell in cells]
        for index, (cell, state) in enumerate(zip(cells, states, strict=True)):
            typer.echo(f"[{index + 1}/{len(cells)}] {cell.name}: {state}")
        done = states.count("done")
        typer.echo(f"{done} of {len(cells)} cells done, {len(cells) - done} to run")
        if write_plan:
            plan = write_plan_file(Path(out), command, [c.name for c in cells])
            typer.echo(f"wrote {plan}")
        return
    summary = run_benchmark(
        task_list,
        method_list,
        list(range(seeds)),
        Path(out),
        preset_name=preset_name,
        episodes=episodes,
        num_candidates=num_candidates,
        executor=executor,  # type: ignore[arg-type]
        address=address,
        progress=not quiet,
        command=command,
        eval_every=eval_every,
        **overrides,
    )
    typer.echo(format_table(summary))


@app.command("report")
@_clean_errors
def report_command(
    out: Annotated[str, typer.Argument(help="A benchmark output folder.")],
) -> None:
    """Rebuild benchmark.md / benchmark.json from a benchmark folder's cell JSONs."""

    from doctor_rl.experiments.benchmark import format_table, report

    typer.echo(format_table(report(Path(out))))


@baselines_app.command("setup-d3rlpy")
@_clean_errors
def setup_d3rlpy(
    path: Annotated[
        str | None, typer.Option(help="Where to create the venv (default ~/.cache/doctor-rl).")
    ] = None,
) -> None:
    """Create d3rlpy's own virtual environment (it pins gymnasium 1.0, we need ≥ 1.2)."""

    from doctor_rl.external.d3rlpy_adapter import DEFAULT_VENV, setup_venv

    python = setup_venv(Path(path) if path else DEFAULT_VENV)
    typer.echo(f"d3rlpy environment ready: {python}")
    if path:
        typer.echo(f"use it with: export DOCTOR_RL_D3RLPY_PYTHON={python}")


@app.command("tasks")
def list_tasks() -> None:
    """The task registry: environments, episode lengths and reference scores."""
    from doctor_rl.tasks import TASKS

    for name, task in TASKS.items():
        ref = task.reference()
        typer.echo(
            f"{name:<26} {task.env_id:<24} T={task.max_episode_steps:<5} "
            f"ref[{task.default_reference}] {ref.min_score:.2f} .. {ref.max_score:.2f}"
        )


@app.command("methods")
def list_methods() -> None:
    """The method registry: what each one trains on and has, and who trains it."""
    from doctor_rl.methods import EXTERNAL, METHODS

    for name, method in METHODS.items():
        has = [
            w
            for w, on in (("masked views", method.masked), ("value head", method.value_head))
            if on
        ]
        typer.echo(f"{name:<10} doctor-rl  {', '.join(has) or '—'}")
    for name, library in EXTERNAL.items():
        typer.echo(f"{name:<10} {library}")
