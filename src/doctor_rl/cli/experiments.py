"""``doctor-rl experiment alignment`` (E2–E5) and ``experiment compute`` (E6)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from doctor_rl.cli._common import (
    EVAL_MODES,
    MaskRatiosOpt,
    ReconWeightsOpt,
    ReturnTokenOpt,
    TDStepsOpt,
    ThreadsOpt,
    _clean_errors,
    _floats,
    app,
    experiment_app,
    masking_overrides,
    token_overrides,
)


@experiment_app.command("alignment")
@_clean_errors
def experiment_alignment(
    task: Annotated[str, typer.Option(help="Task name.")] = "maze2d-umaze",
    methods: Annotated[
        str, typer.Option(help="Comma-separated registered methods (`doctor-rl methods`).")
    ] = "doctor,dt,mtm",
    seeds: Annotated[int, typer.Option(help="How many seeds per method.")] = 3,
    first_seed: Annotated[
        int, typer.Option(help="The first seed: runs seeds F..F+S-1 (merge with alignment-merge).")
    ] = 0,
    preset_name: Annotated[str, typer.Option("--preset")] = "cpu",
    out: Annotated[
        str | None, typer.Option(help="Output folder; default runs/alignment-TASK.")
    ] = None,
    dataset: Annotated[str | None, typer.Option(help="Dataset spec; default: the task's.")] = None,
    targets: Annotated[str | None, typer.Option(help="Comma-separated target returns.")] = None,
    grid: Annotated[
        str,
        typer.Option(
            help="Target grid when --targets is not given: linear (--num-targets from the data's "
            "lowest return to --target-max-factor × its best) | literature (RADT's 7 targets "
            "from the 5th to the 95th percentile, and 1.0–3.0 × the best; adds RADT's error)."
        ),
    ] = "linear",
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
    ] = 0.5,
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
    td_steps: TDStepsOpt = None,
    order_weight: Annotated[
        float | None,
        typer.Option(
            help="Doctor's ordering term (issue 38 item 6b, Q-align DT): a raised return token "
            "must not propose an action of lower q. Weight; default 0 (off)."
        ),
    ] = None,
    order_noise: Annotated[
        float | None,
        typer.Option(help="σ of the ordering term's return shift, × the data's best return."),
    ] = None,
    threads: Annotated[int | None, typer.Option(help="torch threads for training.")] = None,
    mask_ratios: MaskRatiosOpt = None,
    recon_weights: ReconWeightsOpt = None,
    return_token: ReturnTokenOpt = None,
    quiet: Annotated[bool, typer.Option("--quiet")] = False,
) -> None:
    """E2 (and E3 with --remove-top, E4 with --num-candidates): achieved vs target return."""

    from doctor_rl.doctor.double_check import DoubleCheckConfig
    from doctor_rl.experiments.alignment import format_report, run_alignment
    from doctor_rl.experiments.controls import selection_mode
    from doctor_rl.methods import preset

    method_list = [m.strip() for m in methods.split(",") if m.strip()]
    given = {
        "steps": steps,
        "value_end": value_end,
        "value_mc_floor": mc_floor,
        "value_design": value_design,
        "value_lr": value_lr,
        "expectile": expectile,
        "td_steps": td_steps,
        "order_weight": order_weight,
        "order_noise": order_noise,
        "threads": threads,
    }
    overrides: dict[str, Any] = {k: v for k, v in given.items() if v is not None}
    overrides.update(masking_overrides(mask_ratios, recon_weights))
    overrides.update(token_overrides(return_token))
    # The configs and the double check check their own fields (names, allowed values)
    # before anything is trained.
    for method in method_list:
        preset(preset_name, task=task, method=method, **overrides)
    if grid not in ("linear", "literature"):
        raise ValueError(f"--grid must be one of linear, literature, got {grid!r}")
    if grid == "literature" and targets is not None:
        raise ValueError("--grid literature sets the targets itself; leave --targets out")
    if mode not in EVAL_MODES:
        raise ValueError(f"--mode must be one of {', '.join(EVAL_MODES)}, got {mode!r}")
    DoubleCheckConfig(mode=selection_mode(mode, offset), candidate_history=candidate_history)
    summary = run_alignment(
        task,
        method_list,
        list(range(first_seed, first_seed + seeds)),
        Path(out or f"runs/alignment-{task}"),
        preset_name=preset_name,
        dataset_spec=dataset,
        targets=_floats(targets),
        grid_kind=grid,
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


@experiment_app.command("alignment-merge")
@_clean_errors
def experiment_alignment_merge(
    files: Annotated[
        list[Path], typer.Argument(help="alignment.json files of runs over disjoint seeds.")
    ],
    out: Annotated[str, typer.Option(help="Output folder for the merged json, md and png.")],
) -> None:
    """Merge E2 runs made over disjoint seeds into one result over all of them."""
    from doctor_rl.experiments.alignment import format_report
    from doctor_rl.experiments.alignment_merge import merge_alignment

    summary = merge_alignment(files, Path(out), command="doctor-rl " + " ".join(sys.argv[1:]))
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
