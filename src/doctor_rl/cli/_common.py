"""What every ``doctor-rl`` command shares: the Typer apps, the checks of numeric and
text options, and the decorator that turns bad input into one line and exit 2."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from functools import wraps
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from doctor_rl.cli.options import check_options, parse_list
from doctor_rl.core.files import disk_message
from doctor_rl.core.run_guard import TrainingInterrupted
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
            check_options(kwargs, func.__name__)
            created = _would_create(kwargs.get("out"))
            return func(*args, **kwargs)
        except TrainingInterrupted as exc:  # Ctrl-C / SIGTERM: checkpointed; keep everything
            typer.echo(f"interrupted: {exc}", err=True)
            raise typer.Exit(exc.exit_code) from None
        except KeyboardInterrupt as exc:  # a second Ctrl-C, or one outside training
            typer.echo(f"interrupted: {exc or 'SIGINT'} (the last checkpoint is kept)", err=True)
            raise typer.Exit(130) from None
        except DatasetError as exc:
            typer.echo(f"error: {exc}", err=True)
        except OSError as exc:
            # What the file system refuses (a name too long, no permission, no space).
            typer.echo(f"error: {disk_message(exc)}", err=True)
        except (NotImplementedError, ValueError) as exc:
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

ThreadsOpt = Annotated[int | None, typer.Option(help="torch threads.")]
TDStepsOpt = Annotated[
    int | None,
    typer.Option(
        help="n of Doctor's n-step TD target: the data's rewards of n steps, then the "
        "target's q (default 1000: the return-to-go on episodes of ≤ 1000 steps; 1: Eq. 5)."
    ),
]


MaskRatiosOpt = Annotated[
    str | None,
    typer.Option(
        help="Doctor / MTM: keep ratios, one drawn per modality and batch, comma-separated "
        "(preset: 0.6,0.7,0.8,0.85,0.9,0.95,1.0; 1.0 keeps the whole history). DT has no "
        "masks and ignores it."
    ),
]
ReconWeightsOpt = Annotated[
    str | None,
    typer.Option(
        help="Doctor / MTM: weights of the returns, states and actions reconstruction terms "
        "(preset: 1,1,1; 0,0,1 trains on the actions alone). DT ignores it."
    ),
]


ReturnTokenOpt = Annotated[
    str | None,
    typer.Option(
        help="The return token of every method: return_to_go (DT's R_t; the default) or "
        "average (MTM's and the paper's released code's average reward-to-go, "
        "R_t · H / (H − t)). docs/method.md."
    ),
]


def token_overrides(return_token: str | None) -> dict[str, Any]:
    """The ``model`` override ``--return-token`` sets (the config checks the value)."""
    return {} if return_token is None else {"model": {"return_token": return_token}}


def masking_overrides(mask_ratios: str | None, recon_weights: str | None) -> dict[str, Any]:
    """The config fields ``--mask-ratios`` and ``--recon-weights`` set (tuples of
    floats); the config checks their values where it is built."""
    chosen: dict[str, Any] = {}
    for option, key, text in (
        ("--mask-ratios", "mask_ratios", mask_ratios),
        ("--recon-weights", "recon_weights", recon_weights),
    ):
        if text is None:
            continue
        try:
            chosen[key] = tuple(float(v) for v in text.split(",") if v.strip())
        except ValueError:
            raise ValueError(f"{option} must be comma-separated numbers, got {text!r}") from None
    return chosen


def _floats(text: str | None, name: str = "targets") -> list[float] | None:
    """The numbers of the comma-separated option ``name`` (checked by ``check_options``
    before the command ran)."""
    return None if text is None else [float(v) for v in parse_list(name, text, float)]
