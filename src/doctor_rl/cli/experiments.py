"""``doctor-rl experiment alignment`` (E2–E5) and ``experiment compute`` (E6)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from doctor_rl.cli._common import (
    EVAL_MODES,
    ThreadsOpt,
    _clean_errors,
    _floats,
    app,
    experiment_app,
)


@experiment_app.command("alignment")
@_clean_errors
def experiment_alignment(
    task: Annotated[str, typer.Option(help="Task name.")] = "maze2d-umaze",
    methods: Annotated[str, typer.Option(help="Comma-separated: doctor,dt,mtm.")] = "doctor,dt,mtm",
    seeds: Annotated[int, typer.Option(help="Seeds 0..S-1 per method.")] = 3,
    preset_name: Annotated[str, typer.Option("--preset")] = "cpu",
    out: Annotated[
        str | None, typer.Option(help="Output folder; default runs/alignment-TASK.")
    ] = None,
    dataset: Annotated[str | None, typer.Option(help="Dataset spec; default: the task's.")] = None,
    targets: Annotated[str | None, typer.Option(help="Comma-separated target returns.")] = None,
    num_targets: Annotated[int, typer.Option(help="Grid size when --targets is not given.")] = 8,
    target_max_factor: Annotated[
        float, typer.Option(help="Grid top = factor × data max (paper: up to 3).")
    ] = 1.5,
    remove_top: Annotated[
        str, typer.Option(help="E3: % of top trajectories removed, e.g. 0,10,30,50.")
    ] = "0",
    num_candidates: Annotated[
        str, typer.Option(help="E4: Doctor's N values, e.g. 2,5,10,100,300.")
    ] = "64",
    return_window_fraction: Annotated[
        float, typer.Option(help="Doctor's δ as a fraction of the data's max return.")
    ] = 0.05,
    episodes: Annotated[int, typer.Option()] = 10,
    discount: Annotated[float, typer.Option(help="γ of every method's return tokens.")] = 1.0,
    steps: Annotated[int | None, typer.Option(help="Override the preset's step count.")] = None,
    value_end: Annotated[
        str | None,
        typer.Option(help="Doctor's q target at episode ends: episode | termination."),
    ] = None,
    mc_floor: Annotated[
        bool | None,
        typer.Option(
            "--mc-floor/--no-mc-floor", help="Lower-bound Doctor's TD target by the return-to-go."
        ),
    ] = None,
    mode: Annotated[
        str,
        typer.Option(
            help="Doctor's selection: alignment | max | random (uniform, ignores q) | offset "
            "(the candidate asked for closest to R + --offset, ignores q)."
        ),
    ] = "alignment",
    offset: Annotated[
        float, typer.Option(help="With --mode offset: c in R + c, in return units.")
    ] = 0.0,
    candidate_history: Annotated[
        str,
        typer.Option(
            help="Doctor's candidate windows: current (only the current return token "
            "differs) | shifted (the past return tokens move with it)."
        ),
    ] = "current",
    bf16: Annotated[
        bool,
        typer.Option(
            "--bf16/--no-bf16",
            help="bf16 autocast of Doctor's / MTM's action-proposing pass (q is always "
            "fp32; DT has none).",
        ),
    ] = False,
    value_design: Annotated[
        str | None, typer.Option(help="Doctor's value head: causal | paper | iql.")
    ] = None,
    value_lr: Annotated[
        float | None, typer.Option(help="Doctor's Q-head learning rate (preset: 1e-4).")
    ] = None,
    expectile: Annotated[
        float | None,
        typer.Option(help="Doctor's TD expectile ν (paper: 0.7 gym, 0.9 Maze2D, 0.8 Adroit)."),
    ] = None,
    td_steps: Annotated[
        int | None, typer.Option(help="n of Doctor's n-step TD target (preset: 1).")
    ] = None,
    threads: Annotated[int | None, typer.Option(help="torch threads for training.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet")] = False,
) -> None:
    """E2 (and E3 with --remove-top, E4 with --num-candidates): achieved vs target return."""

    from doctor_rl.experiments.alignment import format_report, run_alignment
    from doctor_rl.methods import METHODS

    method_list = [m.strip() for m in methods.split(",") if m.strip()]
    for method in method_list:
        if method not in METHODS:
            raise ValueError(f"unknown method '{method}' ({', '.join(METHODS)})")
    overrides: dict[str, Any] = {} if steps is None else {"steps": steps}
    if value_end is not None:
        if value_end not in ("episode", "termination"):
            raise ValueError(f"--value-end must be episode or termination, got {value_end!r}")
        overrides["value_end"] = value_end
    if mc_floor is not None:
        overrides["value_mc_floor"] = mc_floor
    if value_design is not None:
        if value_design not in ("causal", "paper", "iql"):
            raise ValueError(f"--value-design must be causal, paper or iql, got {value_design!r}")
        overrides["value_design"] = value_design
    if value_lr is not None:
        if value_lr <= 0:
            raise ValueError(f"--value-lr must be positive, got {value_lr}")
        overrides["value_lr"] = value_lr
    if expectile is not None:
        if not 0 < expectile < 1:
            raise ValueError(f"--expectile must be in (0, 1), got {expectile}")
        overrides["expectile"] = expectile
    if td_steps is not None:
        if td_steps < 1:
            raise ValueError(f"--td-steps must be ≥ 1, got {td_steps}")
        overrides["td_steps"] = td_steps
    if threads is not None:
        overrides["threads"] = threads
    if mode not in EVAL_MODES:
        raise ValueError(f"--mode must be one of {', '.join(EVAL_MODES)}, got {mode!r}")
    if candidate_history not in ("current", "shifted"):
        raise ValueError(
            f"--candidate-history must be current or shifted, got {candidate_history!r}"
        )
    summary = run_alignment(
        task,
        method_list,  # type: ignore[arg-type]
        list(range(seeds)),
        Path(out or f"runs/alignment-{task}"),
        preset_name=preset_name,
        dataset_spec=dataset,
        targets=_floats(targets),
        num_targets=num_targets,
        target_max_factor=target_max_factor,
        remove_top=[v / 100 for v in _floats(remove_top) or [0.0]],
        num_candidates=[int(v) for v in _floats(num_candidates) or [64]],
        return_window_fraction=return_window_fraction,
        selection_mode=mode,
        target_offset=offset,
        candidate_history=candidate_history,
        bf16=bf16,
        episodes=episodes,
        discount=discount,
        progress=not quiet,
        command="doctor-rl " + " ".join(sys.argv[1:]),
        **overrides,
    )
    typer.echo(format_report(summary))


@experiment_app.command("compute")
@_clean_errors
def experiment_compute(
    task: Annotated[str, typer.Option(help="Task whose sizes are used.")] = "hopper-medium-replay",
    preset_name: Annotated[str, typer.Option("--preset")] = "cpu",
    batch_sizes: Annotated[str, typer.Option(help="Batches besides the preset's.")] = "2048",
    num_candidates: Annotated[str, typer.Option(help="Doctor's N values.")] = "300,1",
    repeats: Annotated[int, typer.Option(help="Timed training steps per row.")] = 10,
    warmup: Annotated[int, typer.Option(help="Untimed steps before each row.")] = 3,
    threads: ThreadsOpt = None,
    device: Annotated[str, typer.Option(help="torch device.")] = "cpu",
    out: Annotated[str, typer.Option(help="Output folder.")] = "runs/compute",
) -> None:
    """E6: time per training step and per inference step, Doctor vs MTM vs DT."""

    from doctor_rl.experiments.compute import format_compute, run_compute

    summary = run_compute(
        Path(out),
        task=task,
        preset_name=preset_name,
        batch_sizes=[int(v) for v in _floats(batch_sizes) or []],
        num_candidates=[int(v) for v in _floats(num_candidates) or [300, 1]],
        repeats=repeats,
        warmup=warmup,
        threads=threads,
        device=device,
        command="doctor-rl " + " ".join(sys.argv[1:]),
    )
    typer.echo(format_compute(summary))


@app.command("results")
@_clean_errors
def results(
    root: Annotated[Path, typer.Argument(help="The results folder.")] = Path("docs/results"),
    check: Annotated[
        bool, typer.Option("--check", help="Write nothing; exit 1 if a README is out of date.")
    ] = False,
) -> None:
    """Rewrite the file lists of every experiment folder's README.md and the index page."""
    from doctor_rl.experiments.results_index import write_index

    if not root.is_dir():
        raise ValueError(f"{root}: no such folder")
    stale = write_index(root, check=check)
    for path in stale:
        typer.echo(f"{'out of date' if check else 'rewrote'}: {path}")
    if check and stale:
        raise typer.Exit(1)
