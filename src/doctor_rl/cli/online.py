"""``doctor-rl finetune`` and ``experiment online``: online fine-tuning (paper 3.3)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from doctor_rl.cli._common import (
    ThreadsOpt,
    _clean_errors,
    _floats,
    app,
    experiment_app,
)


def _finetune_config(**options: Any) -> Any:
    from doctor_rl.finetune import EXPLORE_RULES, FinetuneConfig

    if options.get("explore") is not None and options["explore"] not in EXPLORE_RULES:
        rules = ", ".join(EXPLORE_RULES)
        raise ValueError(f"--explore must be one of {rules}: {options['explore']!r}")
    config = FinetuneConfig(**{k: v for k, v in options.items() if v is not None})
    config.check()
    return config


EnvStepsOpt = Annotated[int, typer.Option(help="Environment steps to spend (paper: 200k).")]
UpdatesOpt = Annotated[int, typer.Option(help="Gradient updates after each episode (paper: 200).")]
TopOpt = Annotated[float, typer.Option(help="Share of offline episodes (best first) kept.")]
BetaOpt = Annotated[float, typer.Option(help="Boltzmann β on the normalised value scale.")]
CandidatesOpt = Annotated[int, typer.Option(help="N of the explorer's double check (paper: 300).")]
WindowOpt = Annotated[float, typer.Option(help="δ = factor × the exploration target (paper: 2).")]
EvalEveryOpt = Annotated[int, typer.Option(help="Environment steps between evaluations.")]
EvalEpisodesOpt = Annotated[int, typer.Option(help="Episodes per evaluation.")]
EvalCandidatesOpt = Annotated[int, typer.Option(help="N of the evaluation's double check.")]


@app.command("finetune")
@_clean_errors
def finetune_command(
    run: Annotated[str, typer.Argument(help="A trained Doctor run folder (or checkpoint folder).")],
    out: Annotated[str, typer.Option(help="Fine-tuning run folder.")] = "runs/finetune",
    env_steps: EnvStepsOpt = 200_000,
    explore: Annotated[
        str, typer.Option(help="boltzmann (Eq. 9), max (argmax q) or single (no double check).")
    ] = "boltzmann",
    updates_per_episode: UpdatesOpt = 200,
    top_fraction: TopOpt = 0.05,
    beta: BetaOpt = 100.0,
    num_candidates: CandidatesOpt = 64,
    window_factor: WindowOpt = 2.0,
    target_return: Annotated[
        float | None, typer.Option(help="Exploration target; default: the data's max return.")
    ] = None,
    eval_every: EvalEveryOpt = 20_000,
    eval_episodes: EvalEpisodesOpt = 10,
    eval_num_candidates: EvalCandidatesOpt = 64,
    seed: Annotated[int, typer.Option(help="Seed of episodes, explorer, windows, masks.")] = 0,
    threads: ThreadsOpt = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the run in --out.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
) -> None:
    """Fine-tune a trained Doctor online, exploring with the double check (paper Eq. 9)."""
    from doctor_rl.finetune import finetune

    config = _finetune_config(
        env_steps=env_steps,
        explore=explore,
        updates_per_episode=updates_per_episode,
        top_fraction=top_fraction,
        beta=beta,
        num_candidates=num_candidates,
        window_factor=window_factor,
        target_return=target_return,
        eval_every=eval_every,
        eval_episodes=eval_episodes,
        eval_num_candidates=eval_num_candidates,
        seed=seed,
        threads=threads,
    )
    summary = finetune(run, out, config, resume=resume, progress=not quiet)
    before, after = summary["before"], summary["after"]
    typer.echo(
        f"{summary['episodes']} episodes, {summary['env_steps']} env steps, "
        f"{summary['updates']} updates: normalised score {before['normalized_mean']:.1f} → "
        f"{after['normalized_mean']:.1f} (return {before['return_mean']:.1f} → "
        f"{after['return_mean']:.1f}); wrote {out}"
    )


@experiment_app.command("online")
@_clean_errors
def experiment_online(
    task: Annotated[str, typer.Option(help="Task name.")] = "maze2d-umaze",
    seeds: Annotated[int, typer.Option(help="Seeds 0..S-1.")] = 3,
    preset_name: Annotated[str, typer.Option("--preset")] = "cpu",
    explore: Annotated[
        str, typer.Option(help="Comma-separated rules: boltzmann,single,max.")
    ] = "boltzmann,single",
    out: Annotated[str | None, typer.Option(help="Output; default runs/online-TASK.")] = None,
    dataset: Annotated[str | None, typer.Option(help="Dataset spec; default: the task's.")] = None,
    env_steps: EnvStepsOpt = 200_000,
    report_at: Annotated[
        str, typer.Option(help="Budgets of the table, e.g. 20000,100000,200000.")
    ] = "20000,100000,200000",
    updates_per_episode: UpdatesOpt = 200,
    top_fraction: TopOpt = 0.05,
    beta: BetaOpt = 100.0,
    num_candidates: CandidatesOpt = 64,
    window_factor: WindowOpt = 2.0,
    eval_every: EvalEveryOpt = 20_000,
    eval_episodes: EvalEpisodesOpt = 10,
    eval_num_candidates: EvalCandidatesOpt = 64,
    discount: Annotated[float, typer.Option(help="γ of the offline runs' return tokens.")] = 1.0,
    steps: Annotated[int | None, typer.Option(help="Override the offline preset's steps.")] = None,
    threads: ThreadsOpt = None,
    quiet: Annotated[bool, typer.Option("--quiet")] = False,
) -> None:
    """E5: offline Doctor, then online fine-tuning per exploration rule; before → after."""

    from doctor_rl.experiments.online import format_report, run_online

    rules = [r.strip() for r in explore.split(",") if r.strip()]
    for rule in rules:
        _finetune_config(explore=rule)
    config = _finetune_config(
        env_steps=env_steps,
        updates_per_episode=updates_per_episode,
        top_fraction=top_fraction,
        beta=beta,
        num_candidates=num_candidates,
        window_factor=window_factor,
        eval_every=eval_every,
        eval_episodes=eval_episodes,
        eval_num_candidates=eval_num_candidates,
        threads=threads,
    )
    overrides: dict[str, Any] = {} if steps is None else {"steps": steps}
    if threads is not None:
        overrides["threads"] = threads
    summary = run_online(
        task,
        list(range(seeds)),
        Path(out or f"runs/online-{task}"),
        preset_name=preset_name,
        explore=rules,  # type: ignore[arg-type]
        finetune=config,
        report_at=[int(v) for v in _floats(report_at) or []],
        discount=discount,
        dataset_spec=dataset,
        progress=not quiet,
        command="doctor-rl " + " ".join(sys.argv[1:]),
        **overrides,
    )
    typer.echo(format_report(summary))
