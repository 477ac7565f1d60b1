"""The ``doctor-rl`` command line."""

from __future__ import annotations

import json
import math
import shutil
import sys
from collections.abc import Callable
from functools import wraps
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from doctor_rl.data.validate import DatasetError

app = typer.Typer(
    help="Doctor: return-controllable offline RL (Double Check My Desired Return).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
data_app = typer.Typer(
    help="Build, inspect, list and validate offline datasets.", no_args_is_help=True
)
app.add_typer(data_app, name="data")
experiment_app = typer.Typer(help="The paper's experiments (E2–E6).", no_args_is_help=True)
app.add_typer(experiment_app, name="experiment")
baselines_app = typer.Typer(help="Baselines from other libraries (d3rlpy).", no_args_is_help=True)
app.add_typer(baselines_app, name="baselines")

F = TypeVar("F", bound=Callable[..., Any])

EXIT_BAD_INPUT = 2
# The double check's selection rules an evaluation may ask for (boltzmann is the
# online explorer's, set by `finetune --explore`).
EVAL_MODES = ("alignment", "max", "random", "offset")


# Every command's numeric options, checked by name before the command runs (one rule
# per name, whatever the command): counts are at least 1, seeds at least 0, and every
# float is finite. Ranges that depend on the option (a discount in (0, 1], β ≥ 0, …)
# are checked where the value is used (TrainConfig, DoubleCheckConfig).
_AT_LEAST = {
    "seed": 0,
    "warmup": 0,
    "updates_per_episode": 0,
    **{
        name: 1
        for name in (
            "steps",
            "seeds",
            "episodes",
            "eval_episodes",
            "num_candidates",
            "eval_num_candidates",
            "num_targets",
            "threads",
            "policy_steps",
            "checkpoint_every",
            "dataset_steps",
            "env_steps",
            "eval_every",
            "td_steps",
            "repeats",
        )
    },
}


# Text options that name a place or a thing: an empty one would silently mean the current
# folder (``--out ""``) or the default dataset (``--dataset ""``).
_NOT_EMPTY = ("out", "dataset", "task", "tasks", "methods", "run", "spec")


def check_options(options: dict[str, Any]) -> None:
    """Refuse, in one line naming the option, a count below its minimum, a float that is
    NaN or infinite (``--target-return nan`` would run and write NaN into a JSON), or an
    empty folder / dataset / task name."""
    for name, value in options.items():
        flag = "--" + name.replace("_", "-")
        if isinstance(value, bool) or value is None:
            continue
        if isinstance(value, str) and name in _NOT_EMPTY and not value.strip():
            raise ValueError(f"{flag} must not be empty")
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"{flag} must be a finite number, got {value}")
        least = _AT_LEAST.get(name)
        if isinstance(value, int) and least is not None and value < least:
            raise ValueError(f"{flag} must be at least {least}, got {value}")


def _would_create(out: Any) -> Path | None:
    """The outermost folder (or file) that ``--out`` names and that does not exist yet: what
    a command refused part-way leaves behind, and so what it removes."""
    if not isinstance(out, str):
        return None
    path = Path(out).absolute()
    if path.exists():
        return None
    while not path.parent.exists():
        path = path.parent
    return path


def _remove(path: Path) -> None:
    """Remove what a refused command created, unless it holds trained work (a checkpoint,
    a benchmark cell): a sweep sharing a new folder with this one may have written it."""
    if path.is_dir() and (
        next(path.rglob("LATEST"), None) is not None
        or next(path.rglob("cells/*.json"), None) is not None
    ):
        return
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink(missing_ok=True)


def _clean_errors(func: F) -> F:
    """Turn the errors a user can cause into one line on stderr and exit status 2."""

    @wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        created = None
        try:
            check_options(kwargs)
            created = _would_create(kwargs.get("out"))
            return func(*args, **kwargs)
        except DatasetError as exc:
            typer.echo(f"error: {exc}", err=True)
        except (OSError, NotImplementedError, ValueError) as exc:
            # OSError: what the file system refuses (a name too long, no permission, no space).
            typer.echo(f"error: {exc}", err=True)
        except KeyError as exc:
            typer.echo(f"error: {exc.args[0] if exc.args else exc}", err=True)
        if created is not None:
            _remove(created)
        raise typer.Exit(EXIT_BAD_INPUT)

    return wrapper  # type: ignore[return-value]


SpecArg = Annotated[
    str,
    typer.Argument(help="A task name (e.g. maze2d-umaze), a Minari dataset id, or an HDF5 path."),
]
TaskOpt = Annotated[
    str | None,
    typer.Option(
        help="Validate against this task's environment sizes (default: the task named by SPEC)."
    ),
]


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
) -> None:
    """Build a D4RL-style dataset locally and write it to the Minari folder.

    Locomotion builds train the robot's behaviour agent with Stable-Baselines3 first
    (`pip install "doctor-rl\\[behaviour]"`), checkpointing as they go: re-running the same
    command resumes."""
    from doctor_rl.data import recorded
    from doctor_rl.data.build import build_dataset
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
    note = recorded.before_build(resolved.name, seed, steps, reduced)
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
    from doctor_rl.tasks import TASKS

    typer.echo(f"Minari folder: {minari_io.datasets_root()}")
    known: set[str] = set()
    for name, task in TASKS.items():
        ids = [task.local_dataset_id] + ([task.minari_id] if task.minari_id else [])
        known.update(ids)
        present = [i for i in ids if minari_io.is_local(i)]
        buildable = "buildable" if task.family == "maze2d" else "load only"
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
_PRESET_SIZE_FIELDS = ("model", "batch_size", "context", "warmup_steps", "checkpoint_every")


@app.command("train")
@_clean_errors
def train(
    task: Annotated[str | None, typer.Option(help="Task name [default: maze2d-umaze].")] = None,
    preset_name: Annotated[
        str | None, typer.Option("--preset", help="paper, cpu or tiny [default: cpu].")
    ] = None,
    method: Annotated[str | None, typer.Option(help="doctor, mtm or dt [default: doctor].")] = None,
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
    value_design: Annotated[str | None, typer.Option(help="causal, paper or iql.")] = None,
    td_steps: Annotated[
        int | None, typer.Option(help="n of Doctor's n-step TD target (preset: 1).")
    ] = None,
    bf16: Annotated[bool | None, typer.Option("--bf16/--no-bf16", help="bf16 autocast.")] = None,
    threads: Annotated[int | None, typer.Option(help="torch threads.")] = None,
    device: Annotated[
        str | None, typer.Option(help="torch device, e.g. cuda (default cpu).")
    ] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the run in --out.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
) -> None:
    """Train Doctor (paper Eq. 6), or a baseline with --method, and checkpoint into --out."""
    from pathlib import Path

    from doctor_rl.config import TrainConfig, preset
    from doctor_rl.train import Trainer

    run_dir = Path(out)
    chosen: dict[str, Any] = {
        "task": task,
        "method": method,
        "seed": seed,
        "dataset": dataset,
        "discount": discount,
        "value_design": value_design,
        "td_steps": td_steps,
        "bf16": bf16,
        "device": device,
    }
    if resume and (run_dir / "config.json").is_file():
        # The run's config is the one used; an option given that says otherwise is refused
        # (it was silently ignored: `--resume --task other` went on training the old task).
        config = TrainConfig.load(run_dir / "config.json")
        contradicted = [
            f"--{key.replace('_', '-')} {value} (the run's: {getattr(config, key)})"
            for key, value in chosen.items()
            if value is not None and value != getattr(config, key)
        ]
        if preset_name is not None:
            sizes = preset(preset_name, task=config.task, method=config.method)
            if any(getattr(sizes, key) != getattr(config, key) for key in _PRESET_SIZE_FIELDS):
                contradicted.append(f"--preset {preset_name} (the run's sizes are not its)")
        if contradicted:
            raise ValueError(
                f"{run_dir} holds a run trained with other options: {'; '.join(contradicted)}. "
                "Resume without them (the run's config is used) or choose another --out"
            )
        if steps is not None:
            config.steps = steps
        if threads is not None:
            config.threads = threads
    else:
        overrides: dict[str, Any] = {"seed": 0 if seed is None else seed, "dataset": dataset}
        for key in ("discount", "value_design", "td_steps", "bf16", "device"):
            if chosen[key] is not None:
                overrides[key] = chosen[key]
        for key, value in (("steps", steps), ("threads", threads)):
            if value is not None:
                overrides[key] = value
        method = method or "doctor"
        if method not in ("doctor", "mtm", "dt"):
            raise ValueError(f"--method must be doctor, mtm or dt, got {method}")
        config = preset(
            preset_name or "cpu",
            task=task or "maze2d-umaze",
            method=method,  # type: ignore[arg-type]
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
        float | None, typer.Option(help="Desired return (token units).")
    ] = None,
    target_score: Annotated[
        float | None, typer.Option(help="Desired normalised score instead.")
    ] = None,
    episodes: Annotated[int, typer.Option(help="Episodes, run in parallel.")] = 10,
    seed: Annotated[int, typer.Option(help="Episode i is seeded seed + i.")] = 0,
    num_candidates: Annotated[int, typer.Option(help="N of the double check (1: off).")] = 300,
    mode: Annotated[
        str,
        typer.Option(
            help="alignment (argmin |q − R|), max (argmax q), random (uniform: a control) or "
            "offset (the candidate asked for closest to R + --offset: a control)."
        ),
    ] = "alignment",
    offset: Annotated[
        float, typer.Option(help="With --mode offset: c in R + c, in return units.")
    ] = 0.0,
    return_window: Annotated[
        float | None, typer.Option(help="δ; default 5% of the data's max return.")
    ] = None,
    out: Annotated[
        str | None, typer.Option(help="Result JSON path; default RUN/eval/….json.")
    ] = None,
    device: Annotated[str, typer.Option(help="torch device of the model, e.g. cuda.")] = "cpu",
    quiet: Annotated[bool, typer.Option("--quiet")] = False,
) -> None:
    """Evaluate a trained run at a target return; print mean ± std and the normalised score."""
    from pathlib import Path

    from doctor_rl.agent import load
    from doctor_rl.double_check import DoubleCheckConfig
    from doctor_rl.evaluate import evaluate

    if mode not in EVAL_MODES:
        raise ValueError(f"--mode must be one of {', '.join(EVAL_MODES)}, got {mode!r}")
    agent = load(run, device=device)
    target = agent.resolve_target(target_return, target_score)
    check = DoubleCheckConfig(
        num_candidates=num_candidates,
        mode=mode,  # type: ignore[arg-type]
        return_window=return_window,
        target_offset=offset,
    )
    result = evaluate(
        agent, target, episodes=episodes, seed=seed, double_check=check, progress=not quiet
    )
    path = (
        Path(out)
        if out
        else agent.run_dir
        / "eval"
        / f"target_{target:g}_seed{seed}_N{num_candidates}_{check.selection_tag()}.json"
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
        typer.Option(help="Also copy quickstart.md/.json/.png here (e.g. docs/results)."),
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet")] = False,
) -> None:
    """The skill dial: build a dataset of weak to good behaviour, train Doctor, ask for
    returns across the data's range and above it; print the table, write plot and JSON."""
    from pathlib import Path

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
    )
    typer.echo(job.format_table(summary))
    typer.echo(f"wrote {Path(out) / 'quickstart.png'} and {Path(out) / 'quickstart.json'}")
    if publish is not None:
        for path in job.publish(Path(out), Path(publish)):
            typer.echo(f"published {path}")


def _floats(text: str | None) -> list[float] | None:
    return None if text is None else [float(v) for v in text.split(",") if v.strip()]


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
    from pathlib import Path

    from doctor_rl.experiments.alignment import format_report, run_alignment

    method_list = [m.strip() for m in methods.split(",") if m.strip()]
    for method in method_list:
        if method not in ("doctor", "dt", "mtm"):
            raise ValueError(f"unknown method '{method}' (doctor, dt, mtm)")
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
        selection_mode=mode,  # type: ignore[arg-type]
        target_offset=offset,
        candidate_history=candidate_history,  # type: ignore[arg-type]
        bf16=bf16,
        episodes=episodes,
        discount=discount,
        progress=not quiet,
        command="doctor-rl " + " ".join(sys.argv[1:]),
        **overrides,
    )
    typer.echo(format_report(summary))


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
ThreadsOpt = Annotated[int | None, typer.Option(help="torch threads.")]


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
    from pathlib import Path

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


@app.command("benchmark")
@_clean_errors
def benchmark_command(
    tasks: Annotated[str, typer.Option(help="Comma-separated task names.")] = "maze2d-umaze",
    methods: Annotated[
        str, typer.Option(help="Comma-separated: doctor,mtm,dt,iql,cql,td3bc,bc.")
    ] = "doctor,mtm,dt",
    seeds: Annotated[int, typer.Option(help="Seeds 0..S-1 per (task, method).")] = 3,
    preset_name: Annotated[str, typer.Option("--preset")] = "cpu",
    out: Annotated[str, typer.Option(help="Output folder (cells, runs, table).")] = "results/bench",
    episodes: Annotated[int, typer.Option(help="Evaluation episodes per checkpoint.")] = 10,
    num_candidates: Annotated[int, typer.Option(help="Doctor's N at evaluation.")] = 64,
    steps: Annotated[int | None, typer.Option(help="Override the preset's step count.")] = None,
    executor: Annotated[str, typer.Option(help="local (sequential) or ray.")] = "local",
    address: Annotated[
        str | None, typer.Option(help="Ray cluster address (default: start a local one).")
    ] = None,
    threads: ThreadsOpt = None,
    device: Annotated[str | None, typer.Option(help="torch device of the cells.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet")] = False,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="List the cells and where each stands; run none.")
    ] = False,
) -> None:
    """Train and evaluate every (task, method, seed) cell; write cells/*.json and the table."""
    from pathlib import Path

    from doctor_rl.experiments.benchmark import cell_state, format_table, plan_cells, run_benchmark

    overrides: dict[str, Any] = {}
    for key, value in (("steps", steps), ("threads", threads), ("device", device)):
        if value is not None:
            overrides[key] = value
    if executor not in ("local", "ray"):
        raise ValueError(f"--executor must be local or ray, got {executor!r}")
    task_list = [t.strip() for t in tasks.split(",") if t.strip()]
    method_list = [m.strip() for m in methods.split(",") if m.strip()]
    if dry_run:
        cells = plan_cells(
            task_list,
            method_list,
            list(range(seeds)),
            preset=preset_name,
            episodes=episodes,
            num_candidates=num_candidates,
            overrides=overrides,
        )
        states = [cell_state(cell, Path(out)) for cell in cells]
        for index, (cell, state) in enumerate(zip(cells, states, strict=True)):
            typer.echo(f"[{index + 1}/{len(cells)}] {cell.name}: {state}")
        done = states.count("done")
        typer.echo(f"{done} of {len(cells)} cells done, {len(cells) - done} to run")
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
        command="doctor-rl " + " ".join(sys.argv[1:]),
        **overrides,
    )
    typer.echo(format_table(summary))


@app.command("report")
@_clean_errors
def report_command(
    out: Annotated[str, typer.Argument(help="A benchmark output folder.")],
) -> None:
    """Rebuild benchmark.md / benchmark.json from a benchmark folder's cell JSONs."""
    from pathlib import Path

    from doctor_rl.experiments.benchmark import format_table, report

    typer.echo(format_table(report(Path(out))))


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
    from pathlib import Path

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


@baselines_app.command("setup-d3rlpy")
@_clean_errors
def setup_d3rlpy(
    path: Annotated[
        str | None, typer.Option(help="Where to create the venv (default ~/.cache/doctor-rl).")
    ] = None,
) -> None:
    """Create d3rlpy's own virtual environment (it pins gymnasium 1.0, we need ≥ 1.2)."""
    from pathlib import Path

    from doctor_rl.baselines.d3rlpy_adapter import DEFAULT_VENV, setup_venv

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


def main() -> None:
    from doctor_rl.provenance import code_version

    code_version()  # the version of the code this process loads, before it can change
    app()


if __name__ == "__main__":
    main()
