"""``doctor-rl train``, ``eval`` and ``quickstart``."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from doctor_rl.cli._common import (
    EVAL_MODES,
    MaskRatiosOpt,
    ReconWeightsOpt,
    ReturnTokenOpt,
    _clean_errors,
    app,
    masking_overrides,
    token_overrides,
)

if TYPE_CHECKING:
    from doctor_rl.config import TrainConfig

_PRESET_SIZE_FIELDS = ("model", "batch_size", "context", "warmup_steps", "checkpoint_every")


def _setting(config: TrainConfig, name: str) -> Any:
    """A field of ``config`` by its option name (runtime settings live in ``runtime``)."""
    from doctor_rl.config import EXPERIMENTAL_FIELDS, RUNTIME_FIELDS

    if name == "return_token":
        return config.model.return_token
    if name in EXPERIMENTAL_FIELDS:
        return getattr(config.experimental, name)
    return getattr(config.runtime if name in RUNTIME_FIELDS else config, name)


@app.command("train")
@_clean_errors
def train(
    task: Annotated[str | None, typer.Option(help="Task name [default: maze2d-umaze].")] = None,
    preset_name: Annotated[
        str | None, typer.Option("--preset", help="paper, cpu or tiny [default: cpu].")
    ] = None,
    method: Annotated[
        str | None,
        typer.Option(
            help="A registered method (`doctor-rl methods` lists them) [default: doctor]."
        ),
    ] = None,
    seed: Annotated[
        int | None,
        typer.Option(help="Seed of sampling, masks, initialisation, dropout [default: 0]."),
    ] = None,
    out: Annotated[
        str, typer.Option(help="Run folder (checkpoints, logs, config).")
    ] = "runs/doctor",
    dataset: Annotated[str | None, typer.Option(help="Dataset spec; default: the task's.")] = None,
    steps: Annotated[int | None, typer.Option(help="Override the preset's step count.")] = None,
    discount: Annotated[float | None, typer.Option(help="Override γ.")] = None,
    bf16: Annotated[bool | None, typer.Option("--bf16/--no-bf16", help="bf16 autocast.")] = None,
    threads: Annotated[int | None, typer.Option(help="torch threads.")] = None,
    device: Annotated[
        str | None, typer.Option(help="torch device, e.g. cuda (default cpu).")
    ] = None,
    mask_ratios: MaskRatiosOpt = None,
    recon_weights: ReconWeightsOpt = None,
    return_token: ReturnTokenOpt = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the run in --out.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
) -> None:
    """Train Doctor (paper Eq. 6), or a baseline with --method, and checkpoint into --out."""

    from doctor_rl.config import TrainConfig
    from doctor_rl.methods import preset
    from doctor_rl.train import Trainer

    run_dir = Path(out)
    chosen: dict[str, Any] = {
        "task": task,
        "method": method,
        "seed": seed,
        "dataset": dataset,
        "discount": discount,
        "bf16": bf16,
        "device": device,
        "mask_ratios": None,
        "recon_weights": None,
        **masking_overrides(mask_ratios, recon_weights),
        "return_token": return_token,
    }
    if resume and (run_dir / "config.json").is_file():
        # The run's config is the one used; an option given that says otherwise is refused
        # (it was silently ignored: `--resume --task other` went on training the old task).
        config = TrainConfig.load(run_dir / "config.json")
        contradicted = [
            f"--{key.replace('_', '-')} {value} (the run's: {_setting(config, key)})"
            for key, value in chosen.items()
            if value is not None and value != _setting(config, key)
        ]
        if preset_name is not None:
            sizes = preset(preset_name, task=config.task, method=config.method)
            # the model's token and attention are choices of the run, not sizes of a preset
            sizes.model = dataclasses.replace(
                sizes.model,
                return_token=config.model.return_token,
                attention=config.model.attention,
            )
            if any(_setting(sizes, k) != _setting(config, k) for k in _PRESET_SIZE_FIELDS):
                contradicted.append(f"--preset {preset_name} (the run's sizes are not its)")
        if contradicted:
            raise ValueError(
                f"{run_dir} holds a run trained with other options: {'; '.join(contradicted)}. "
                "Resume without them (the run's config is used) or choose another --out"
            )
        if steps is not None:
            config.steps = steps
        if threads is not None:
            config.runtime.threads = threads
    else:
        overrides: dict[str, Any] = {"seed": 0 if seed is None else seed, "dataset": dataset}
        for key in (
            "discount",
            "bf16",
            "device",
            "mask_ratios",
            "recon_weights",
        ):
            if chosen[key] is not None:
                overrides[key] = chosen[key]
        overrides.update(token_overrides(return_token))
        for key, value in (("steps", steps), ("threads", threads)):
            if value is not None:
                overrides[key] = value
        method = method or "doctor"
        from doctor_rl.methods import METHODS

        if method not in METHODS:
            raise ValueError(f"--method must be one of {', '.join(METHODS)}, got {method}")
        config = preset(
            preset_name or "cpu",
            task=task or "maze2d-umaze",
            method=method,
            **overrides,
        )
    summary = Trainer(config, run_dir, progress=not quiet).train(resume=resume)
    checkpoint = run_dir / summary["checkpoint"]
    typer.echo(f"trained {summary['steps']} steps in {summary['wall_s']} s → {checkpoint}")


@app.command("eval")
@_clean_errors
def eval_command(
    run: Annotated[str, typer.Argument(help="Run folder (or one checkpoint folder).")],
    target_return: Annotated[
        float | None,
        typer.Option(help="Desired return, in return units (what the environment pays)."),
    ] = None,
    target_score: Annotated[
        float | None, typer.Option(help="Desired normalised score instead.")
    ] = None,
    episodes: Annotated[int, typer.Option(help="Episodes, run in parallel.")] = 10,
    seed: Annotated[int, typer.Option(help="Episode i is seeded seed + i.")] = 0,
    num_candidates: Annotated[
        int | None, typer.Option(help="N of the double check (1: off) [default: 300].")
    ] = None,
    mode: Annotated[
        str | None,
        typer.Option(
            help="alignment (argmin |q − R|), max (argmax q), random (uniform: a control) or "
            "offset (the candidate asked for closest to R + --offset: a control) "
            "[default: alignment]."
        ),
    ] = None,
    offset: Annotated[
        float, typer.Option(help="With --mode offset: c in R + c, in return units.")
    ] = 0.0,
    return_window: Annotated[
        float | None, typer.Option(help="δ in return units; default 50% of the data's max return.")
    ] = None,
    out: Annotated[
        str | None, typer.Option(help="Result JSON path; default RUN/eval/….json.")
    ] = None,
    device: Annotated[str, typer.Option(help="torch device of the model, e.g. cuda.")] = "cpu",
    quiet: Annotated[bool, typer.Option("--quiet")] = False,
) -> None:
    """Evaluate a trained run at a target return; print mean ± std and the normalised score."""

    from doctor_rl.agent import load
    from doctor_rl.doctor.double_check import DoubleCheckConfig
    from doctor_rl.evaluate import evaluate
    from doctor_rl.experiments.controls import selection_mode

    if mode is not None and mode not in EVAL_MODES:
        raise ValueError(f"--mode must be one of {', '.join(EVAL_MODES)}, got {mode!r}")
    agent = load(run, device=device)
    from doctor_rl.methods import get_method

    given = [
        name
        for name, value in (
            ("--num-candidates", num_candidates),
            ("--mode", mode),
            ("--offset", offset or None),
            ("--return-window", return_window),
        )
        if value is not None
    ]
    if given and not get_method(agent.config.method).value_head:
        raise ValueError(
            f"{run} is a {agent.config.method} run: it has no value head to double-check "
            f"with, so it does not use {', '.join(given)}"
        )
    num_candidates = 300 if num_candidates is None else num_candidates
    mode = mode or "alignment"
    target = agent.resolve_target(target_return, target_score)
    check = DoubleCheckConfig(
        num_candidates=num_candidates,
        mode=selection_mode(mode, offset),
        return_window=return_window,
    )
    result = evaluate(
        agent, target, episodes=episodes, seed=seed, double_check=check, progress=not quiet
    )
    path = (
        Path(out)
        if out
        else agent.run_dir
        / "eval"
        / f"target_{target:g}_seed{seed}_N{num_candidates}_{check.mode}.json"
    )
    result.save(path)
    typer.echo(
        f"{agent.task.name}: target {target:.3f} → achieved {result.mean:.2f} ± {result.std:.2f} "
        f"(discounted {result.discounted_returns.mean():.2f}), normalised "
        f"{result.normalized.mean():.1f} ± {result.normalized.std():.1f} "
        f"[{result.payload['reference']['kind']} reference]; wrote {path}"
    )


@app.command("quickstart")
@_clean_errors
def quickstart(
    out: Annotated[str, typer.Option(help="Output folder.")] = "runs/quickstart",
    task: Annotated[
        str, typer.Option(help="hopper-short-replay (the skill dial) or maze2d-umaze.")
    ] = "hopper-short-replay",
    preset_name: Annotated[
        str, typer.Option("--preset", help="cpu: the stage's measured budget; tiny: a smoke run.")
    ] = "cpu",
    seed: Annotated[int, typer.Option()] = 0,
    episodes: Annotated[
        int | None, typer.Option(help="Episodes per target (default: the stage's).")
    ] = None,
    num_candidates: Annotated[
        int | None, typer.Option(help="N of the double check (default: the stage's).")
    ] = None,
    dataset_steps: Annotated[
        int | None, typer.Option(help="maze2d-umaze only: size of its dataset (100k).")
    ] = None,
    publish: Annotated[
        str | None,
        typer.Option(help="Also copy quickstart.md/.json/.png here (docs/results/quickstart)."),
    ] = None,
    threads: Annotated[
        int | None,
        typer.Option(
            help="torch threads (default 2: the recorded tables' count; results depend on it)."
        ),
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet")] = False,
) -> None:
    """The skill dial: build a dataset of weak to good behaviour, train Doctor, ask for
    returns across the data's range and above it; print the table, write plot and JSON."""

    from doctor_rl.experiments import quickstart as job

    summary = job.run_quickstart(
        Path(out),
        task=task,
        preset_name=preset_name,
        seed=seed,
        episodes=episodes,
        num_candidates=num_candidates,
        dataset_steps=dataset_steps,
        progress=not quiet,
        threads=threads,
    )
    typer.echo(job.format_table(summary))
    typer.echo(f"wrote {Path(out) / 'quickstart.png'} and {Path(out) / 'quickstart.json'}")
    if publish is not None:
        for path in job.publish(Path(out), Path(publish)):
            typer.echo(f"published {path}")
