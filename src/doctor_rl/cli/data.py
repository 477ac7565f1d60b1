"""``doctor-rl data``: build, inspect, list and validate datasets."""

from __future__ import annotations

import json
from typing import Annotated, Any

import typer

from doctor_rl.cli._common import (
    SpecArg,
    TaskOpt,
    _clean_errors,
    data_app,
)


@data_app.command("build")
@_clean_errors
def data_build(
    task: Annotated[
        str, typer.Argument(help="Task to build, e.g. maze2d-umaze or maze2d-large-dense.")
    ],
    steps: Annotated[
        int | None, typer.Option(help="Number of steps (default: D4RL's size).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the environment and of all noise.")] = 0,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing dataset.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
    policy_steps: Annotated[
        int | None,
        typer.Option(
            help="Locomotion: env steps of behaviour-agent training (default: the robot's "
            "recipe). A reduced budget trains in its own folder."
        ),
    ] = None,
    checkpoint_every: Annotated[
        int | None,
        typer.Option(help="Locomotion: env steps between behaviour-agent checkpoints."),
    ] = None,
    native: Annotated[
        bool,
        typer.Option(
            "--native",
            help="Build in this process with this CPU's fastest numeric code paths; the "
            "bytes then hold only on this kind of CPU (default: the portable mode, "
            "docs/datasets.md).",
        ),
    ] = False,
) -> None:
    """Build a D4RL-style dataset locally and write it to the Minari folder.

    Locomotion builds train the robot's behaviour agent with Stable-Baselines3 first
    (`pip install "doctor-rl\\[behaviour]"`), checkpointing as they go: re-running the same
    command resumes. By default the build runs in a child process with the CPU's numeric
    code paths pinned, so the same seed gives the same bytes on any x86-64 host."""
    from doctor_rl.data import recorded
    from doctor_rl.data.build import build_dataset
    from doctor_rl.data.portable import BuildMode
    from doctor_rl.tasks import get_task

    resolved = get_task(task)
    total = steps or resolved.default_build_steps
    size = (
        "the learner's data up to the medium policy"
        if resolved.name.endswith("medium-replay")
        else "every transition of a short behaviour run"
        if resolved.name.endswith("short-replay")
        else f"{total} steps"
    )
    typer.echo(f"building {resolved.local_dataset_id}: {size}, seed {seed}", err=True)
    reduced = policy_steps is not None or checkpoint_every is not None
    mode: BuildMode = "native" if native else "portable"
    note = recorded.before_build(resolved.name, seed, steps, reduced, mode)
    if note:
        typer.echo(note, err=True)
    result = build_dataset(
        task,
        steps=steps,
        seed=seed,
        overwrite=force,
        progress=not quiet,
        policy_steps=policy_steps,
        checkpoint_every=checkpoint_every,
        log=lambda message: typer.echo(message, err=True),
        mode=mode,
    )
    stats = result.metadata["return_stats"]
    typer.echo(
        f"wrote {result.dataset_id} to {result.path} in {result.build_seconds:.1f} s: "
        f"{int(stats['episodes'])} episodes, return min/mean/max "
        f"{stats['return_min']:.2f} / {stats['return_mean']:.2f} / {stats['return_max']:.2f}, "
        f"sha256 {result.metadata['content_hash'][:16]}…"
    )
    verdict = recorded.after_build(
        resolved.name,
        seed,
        steps,
        reduced,
        result.metadata["content_hash"],
        result.metadata["package_versions"],
        mode,
    )
    if verdict:
        typer.echo(verdict, err=True)


@data_app.command("info")
@_clean_errors
def data_info(
    spec: SpecArg, task: TaskOpt = None, as_json: Annotated[bool, typer.Option("--json")] = False
) -> None:
    """Load a dataset (validated) and print its statistics, hash and origin."""
    from doctor_rl.data.loaders import load

    dataset = load(spec, task)
    stats = dataset.return_stats()
    content_hash = dataset.content_hash()
    # (a content hash recorded at build that the data no longer match is refused by load)
    built: dict[str, Any] = dataset.metadata.get("doctor_rl", {})
    info: dict[str, Any] = {
        "source": dataset.source,
        "episodes": dataset.num_episodes,
        "steps": dataset.num_steps,
        "obs_dim": dataset.obs_dim,
        "act_dim": dataset.act_dim,
        "return_min": stats["return_min"],
        "return_mean": stats["return_mean"],
        "return_max": stats["return_max"],
        "return_std": stats["return_std"],
        "length_min": int(stats["length_min"]),
        "length_mean": stats["length_mean"],
        "length_max": int(stats["length_max"]),
        "terminated_episodes": int(stats["terminated_episodes"]),
        "content_hash": content_hash,
    }
    if built:
        info.update(
            label=built.get("label"),
            recipe=built.get("recipe", {}).get("name"),
            seed=built.get("seed"),
            built_by=built.get("code_version"),
            # a build from before the modes was native
            build_mode=built.get("build_mode", {}).get("mode", "native"),
            host_cpu=built.get("host_cpu"),
            reference_scores=built.get("reference_scores"),
        )
    elif "ref_min_score" in dataset.metadata:
        info["reference_scores"] = {
            "min": dataset.metadata["ref_min_score"],
            "max": dataset.metadata.get("ref_max_score"),
            "source": "Minari metadata",
        }
    if dataset.metadata.get("repairs"):
        info["repairs"] = dataset.metadata["repairs"]
    if as_json:
        typer.echo(json.dumps(info, indent=2))
        return
    for key, value in info.items():
        if isinstance(value, float):
            value = f"{value:.4g}"
        typer.echo(f"{key:>20}: {value}")


@data_app.command("list")
@_clean_errors
def data_list() -> None:
    """List the tasks with a dataset on this machine, and other local Minari datasets."""
    from doctor_rl.data import minari_io
    from doctor_rl.data.build import has_local_recipe
    from doctor_rl.tasks import TASKS

    typer.echo(f"Minari folder: {minari_io.datasets_root()}")
    known: set[str] = set()
    for name, task in TASKS.items():
        ids = [task.local_dataset_id] + ([task.minari_id] if task.minari_id else [])
        known.update(ids)
        present = [i for i in ids if minari_io.is_local(i)]
        buildable = "buildable" if has_local_recipe(task) else "load only"
        status = ", ".join(present) if present else f"missing ({buildable})"
        typer.echo(f"  {name:<28} {status}")
    root = minari_io.datasets_root()
    others = (
        sorted(
            str(p.parent.relative_to(root))
            for p in root.glob("**/data")
            if p.is_dir() and str(p.parent.relative_to(root)) not in known
        )
        if root.is_dir()
        else []
    )
    for dataset_id in others:
        typer.echo(f"  {'(other)':<28} {dataset_id}")


@data_app.command("validate")
@_clean_errors
def data_validate(
    spec: SpecArg,
    task: TaskOpt = None,
    close_last_episode: Annotated[
        bool,
        typer.Option(
            "--close-last-episode",
            help="Accept an HDF5 file whose last episode has no end; mark it truncated.",
        ),
    ] = False,
) -> None:
    """Check a dataset file or id; exit status 2 and one line naming the problem if it is bad."""
    from doctor_rl.data.loaders import load, sizes_checked_against
    from doctor_rl.tasks import TASKS

    dataset = load(spec, task, close_open_last_episode=close_last_episode)
    for repair in dataset.metadata.get("repairs", []):
        typer.echo(f"repaired: {repair}", err=True)
    checked = sizes_checked_against(spec, task)
    if checked is not None:
        sizes = f"sizes match {checked.name}'s environment {checked.env_id}"
    else:
        fits = [
            t.name
            for t in TASKS.values()
            if (t.obs_dim, t.act_dim) == (dataset.obs_dim, dataset.act_dim)
        ]
        sizes = (
            f"sizes NOT checked (observation {dataset.obs_dim}, action {dataset.act_dim}): "
            "the file does not say which environment it is for; pass --task NAME. "
            + (f"Tasks of these sizes: {', '.join(fits)}" if fits else "No known task has them")
        )
    built = dataset.metadata.get("doctor_rl", {})
    content = (
        "matches the hash recorded at build"
        if isinstance(built, dict) and built.get("content_hash")
        else "no hash recorded in the file"
    )
    typer.echo(
        f"ok: {dataset.source}: {dataset.num_episodes} episodes, {dataset.num_steps} steps, "
        f"sha256 {dataset.content_hash()} ({content}); {sizes}"
    )


# What tells the presets apart; `train --resume --preset X` is refused when these differ.
