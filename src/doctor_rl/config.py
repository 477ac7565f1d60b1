"""Configuration of a Doctor run, and the presets ``paper``, ``cpu`` and ``tiny``.

One dataclass with a comment on every field (the model's sizes in ``model``, how the
run is executed and logged in ``runtime``); a run stores it as ``config.json`` and
everything about the run can be rebuilt from it. Presets differ only in sizes and
budgets; task-family defaults (context length, expectile) come from paper D.2.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from doctor_rl.core.files import write_json
from doctor_rl.core.records import (
    COUNT_MAX,
    SEED_MAX,
    RecordError,
    from_record,
    read_json_object,
    require_int,
    require_real,
)
from doctor_rl.core.runtime_config import RESUME_MAY_CHANGE as RESUME_MAY_CHANGE
from doctor_rl.core.runtime_config import RUNTIME_FIELDS as RUNTIME_FIELDS
from doctor_rl.core.runtime_config import RuntimeConfig as RuntimeConfig
from doctor_rl.experimental_config import EXPERIMENTAL_FIELDS as EXPERIMENTAL_FIELDS
from doctor_rl.experimental_config import ExperimentalConfig as ExperimentalConfig
from doctor_rl.tasks import Family, get_task

Method = str  # a name in the registry, doctor_rl.methods (doctor, mtm, dt, dt_check, …)
Attention = Literal["bidirectional", "causal"]
ReturnToken = Literal["return_to_go", "average"]
TDNormalization = Literal["none", "return_std", "reward"]

# Fields older versions wrote to config.json, with why they went (a clear refusal on load).
RETIRED_FIELDS = {
    "inference_mask_prob": "masking is MTM's AUTO_MASK on every batch since 0.2 "
    "(mask_ratios are keep ratios, mask_mode_weights the modes)",
}

# Upper bounds of the sizes (doctor_rl.core.records.require_int): beyond them a model does not
# fit in any machine's memory, and a window of CONTEXT_MAX steps is 400× the paper's.
WIDTH_MAX = 65_536
LAYERS_MAX = 1024
CONTEXT_MAX = 4096

# Paper D.2: context length and expectile per task family.
CONTEXT_BY_FAMILY: dict[Family, int] = {"locomotion": 4, "maze2d": 10, "adroit": 12}
EXPECTILE_BY_FAMILY: dict[Family, float] = {"locomotion": 0.7, "maze2d": 0.9, "adroit": 0.8}


@dataclass
class ModelConfig:
    width: int = 512  # embedding dimension of every token (paper: 512)
    encoder_layers: int = 2  # bidirectional encoder blocks (paper: 2)
    decoder_layers: int = 1  # bidirectional decoder blocks (paper: 1)
    heads: int = 4  # attention heads (paper: 4)
    dropout: float = 0.1  # dropout in attention and MLPs (paper: 0.1)
    timestep_embedding: bool = True  # add the absolute timestep, as DT does (METHOD.md §2)
    max_timestep: int = 1000  # largest timestep the embedding covers (longer episodes clip)
    value_width: int = 512  # hidden width of the Q head (paper: one 512-wide ReLU layer)
    # Attention of the reconstruction pass. "bidirectional" is the paper's and MTM's model;
    # "causal" (a diagnostic, issue 21) lets each token see only itself and the tokens
    # before it in the order R_0, s_0, a_0, R_1, …, as DT's does.
    attention: Attention = "bidirectional"
    # The return token fed to the transformer (DT, MTM, Doctor alike): "return_to_go" is
    # R_t itself (DT's); "average" is R_t · H / (H − t) with H = max_timestep, the average
    # reward-to-go of MTM and the paper's released code, scaled so t = 0 gives R_0
    # (data.normalization.token_factor; docs/method.md, "The return token").
    return_token: ReturnToken = "return_to_go"

    def __post_init__(self) -> None:
        for name, most in (
            ("width", WIDTH_MAX),
            ("encoder_layers", LAYERS_MAX),
            ("decoder_layers", LAYERS_MAX),
            ("heads", WIDTH_MAX),
            ("max_timestep", COUNT_MAX),
            ("value_width", WIDTH_MAX),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= most:
                raise ValueError(f"model.{name} must be a positive integer ≤ {most}, got {value!r}")
        if self.width % self.heads:
            raise ValueError(
                f"model.width ({self.width}) must be a multiple of model.heads ({self.heads})"
            )
        if not (math.isfinite(self.dropout) and 0.0 <= self.dropout < 1.0):
            raise ValueError(f"model.dropout must be in [0, 1), got {self.dropout!r}")
        for name, allowed in (("return_token", ReturnToken), ("attention", Attention)):
            value = getattr(self, name)
            if value not in get_args(allowed):
                choices = " or ".join(repr(v) for v in get_args(allowed))
                raise ValueError(f"model.{name} must be {choices}, got {value!r}")

    @property
    def token_horizon(self) -> int | None:
        """H of the average token (None: the return-to-go token)."""
        return self.max_timestep if self.return_token == "average" else None


@dataclass
class TrainConfig:
    task: str = "maze2d-umaze"  # task name from the registry
    # a registered method (doctor_rl.methods: doctor, mtm, dt, dt_check, or one added with
    # register_method); checked where the method is looked up, with the registry's names
    method: Method = "doctor"
    dataset: str | None = None  # dataset spec (task name, Minari id, HDF5 path); None: the task's
    context: int | None = None  # window length K; None: paper D.2 per family (4 / 10 / 12)
    batch_size: int = 1024  # windows per step (paper: 1024)
    steps: int = 140_000  # gradient steps (paper: 140k)
    lr: float = 1e-4  # AdamW learning rate of the transformer (paper: 1e-4)
    weight_decay: float = 0.005  # AdamW weight decay (paper: 0.005)
    betas: tuple[float, float] = (0.9, 0.999)  # AdamW betas (paper)
    warmup_steps: int = 40_000  # linear warmup, then cosine decay to lr_floor · lr (paper: 40k)
    lr_floor: float = 0.1  # fraction of lr left at the end of the decay
    value_lr: float = 1e-4  # Adam learning rate of the Q head (paper: 1e-4)
    value_weight_decay: float = 5e-4  # Adam weight decay of the Q head (paper: 5e-4)
    grad_clip: float = 1.0  # global gradient-norm clip
    # γ of the return tokens, the target update R ← (R − r)/γ and the TD target, one value
    # for every method (paper: 0.99). 1.0 (DT's R ← R − r): an error in the token stays
    # additive instead of growing by 1/γ a step (docs/method.md, "The return token").
    discount: float = 1.0
    expectile: float | None = None  # ν of Eq. 5; None: paper per family (0.7 / 0.9 / 0.8)
    # The unit of the TD loss in Eq. 6: "none" (returns and rewards divided by the data's
    # best return, 0.3's unit: the TD term is ≈ 1e-3 of the reconstruction's), "return_std"
    # (divided again by the variance of the scaled return-to-go: TD errors in standard
    # deviations of the return-to-go, as the states are z-scored) or "reward" (by the
    # mean squared scaled reward). Chosen by measurement with td_weight
    # (docs/method.md, "The TD scale").
    td_normalization: TDNormalization = "return_std"
    td_weight: float = 1.0  # weight of the TD loss in Eq. 6, in td_normalization's unit
    target_ema: float = 0.005  # Polyak rate of the EMA target used for the bootstrap
    # Share of each modality's tokens KEPT visible before AUTO_MASK cuts the future, one
    # drawn per modality and batch (paper D.1, "similar to Wu et al. 2023a"; 1.0 keeps all).
    mask_ratios: tuple[float, ...] = (0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0)
    # AUTO_MASK's mode weights (states, returns, actions): the modality from which position
    # p on is masked. Released code: (0, 0, 1); MTM's own config: (0.2, 0.1, 0.7).
    mask_mode_weights: tuple[float, float, float] = (0.0, 0.0, 1.0)
    # Weights of the three reconstruction terms (returns, states, actions) in Eq. 6. MTM
    # and the paper weight them equally; (0, 0, 1) trains on the actions alone.
    recon_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    state_std_floor: float = 1e-3  # lower bound on the state std used for z-scoring
    seed: int = 0  # seeds the sampler, masks, initialisation and dropout
    model: ModelConfig = field(default_factory=ModelConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    # Research knobs (value designs kept for ablation, value end, MC floor, TD length,
    # masked-only loss, the ordering term): doctor_rl.experimental_config.
    experimental: ExperimentalConfig = field(default_factory=ExperimentalConfig)

    def __post_init__(self) -> None:
        """Enumerated fields, counts, rates and the mask settings are checked here, where
        the config is built, with the allowed values in the error."""
        ratios = tuple(self.mask_ratios)
        if not ratios or not all(0.0 < float(r) <= 1.0 for r in ratios):
            raise ValueError(
                f"mask_ratios must be keep ratios in (0, 1] (1.0 keeps every token), got {ratios}"
            )
        weights = tuple(self.mask_mode_weights)
        if len(weights) != 3 or min(weights) < 0 or sum(weights) <= 0:
            raise ValueError(
                "mask_mode_weights must be three non-negative weights of the modes (states, "
                f"returns, actions) with a positive sum, got {weights}"
            )
        recon = tuple(self.recon_weights)
        if (
            len(recon) != 3
            or not all(math.isfinite(w) and w >= 0 for w in recon)
            or sum(recon) <= 0
        ):
            raise ValueError(
                "recon_weights must be three finite non-negative weights of the reconstruction "
                f"terms (returns, states, actions) with a positive sum, got {recon}"
            )
        for name, allowed in (("td_normalization", get_args(TDNormalization)),):
            value = getattr(self, name)
            if value not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {value!r}")
        if self.expectile is not None and not (
            math.isfinite(self.expectile) and 0.0 < self.expectile < 1.0
        ):
            raise ValueError(f"expectile must be in (0, 1) or None, got {self.expectile!r}")
        if not (math.isfinite(self.discount) and 0.0 < self.discount <= 1.0):
            raise ValueError(f"discount must be in (0, 1], got {self.discount}")
        for name in ("batch_size", "steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= COUNT_MAX:
                raise ValueError(f"{name} must be a positive integer ≤ {COUNT_MAX}, got {value!r}")
        for name in ("td_weight",):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and ≥ 0, got {value!r}")
        for name in ("lr", "value_lr", "grad_clip"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite positive number, got {value!r}")
        self._check_ranges()

    def _check_ranges(self) -> None:
        """The fields the checks above leave open: the seed, warm-up, the rates and
        decays (``target_ema`` in (0, 1]), the window length (a negative one reached
        ``torch.zeros`` in ``eval``)."""
        if not isinstance(self.method, str) or not self.method.strip():
            raise ValueError(f"method must be a method name, got {self.method!r}")
        if not isinstance(self.task, str) or not self.task.strip():
            raise ValueError(f"task must be a task name, got {self.task!r}")
        if self.dataset is not None and (
            not isinstance(self.dataset, str) or not self.dataset.strip()
        ):
            raise ValueError(f"dataset must be a dataset spec or null, got {self.dataset!r}")
        if self.context is not None:
            require_int("context", self.context, 1, CONTEXT_MAX)
        require_int("warmup_steps", self.warmup_steps, 0)
        require_int("seed", self.seed, 0, SEED_MAX)
        require_real("lr_floor", self.lr_floor, 0.0, 1.0)
        require_real("target_ema", self.target_ema, 0.0, 1.0, low_open=True)
        for name in ("weight_decay", "value_weight_decay"):
            require_real(name, getattr(self, name), 0.0)
        require_real("state_std_floor", self.state_std_floor, 0.0, low_open=True)
        for index, beta in enumerate(self.betas):
            require_real(f"betas[{index}]", beta, 0.0, 1.0, high_open=True)
        for index, weight in enumerate(self.mask_mode_weights):
            require_real(f"mask_mode_weights[{index}]", weight, 0.0)

    def resolved_context(self) -> int:
        return self.context or CONTEXT_BY_FAMILY[get_task(self.task).family]

    def resolved_expectile(self) -> float:
        return self.expectile or EXPECTILE_BY_FAMILY[get_task(self.task).family]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "config") -> TrainConfig:
        """A config from its JSON form, every field checked against its type (a run
        folder's ``config.json`` is user input: ``where`` names it in errors). A 0.2.0
        config, with the runtime settings at the top level, is read into ``runtime``."""
        return from_record(cls, _migrate(data, where), where, retired=RETIRED_FIELDS)

    def save(self, path: Path) -> None:
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: Path) -> TrainConfig:
        return cls.from_dict(read_json_object(path), str(path))


def _migrate(data: dict[str, Any], where: str) -> dict[str, Any]:
    """Older records kept the runtime settings (before 0.3.0) and the research knobs
    (before 0.4.0) beside the hyper-parameters; they now sit in ``runtime`` and
    ``experimental``. A record with one in both places is refused (which would count?)."""
    for group, names, since in (
        ("runtime", RUNTIME_FIELDS, "0.3.0"),
        ("experimental", EXPERIMENTAL_FIELDS, "0.4.0"),
    ):
        flat = [name for name in names if name in data]
        if not flat:
            continue
        if group in data:
            article = "an" if group[0] in "aeiou" else "a"
            raise RecordError(
                f"{where}: {flat[0]} is given at the top level and {article} {group} object "
                f"is given too; since {since} {', '.join(names)} belong in {group} only"
            )
        data = dict(data)
        data[group] = {name: data.pop(name) for name in flat}
    return data


def shared_preset(name: str, task: str, method: Method) -> TrainConfig:
    """The sizes and budgets every method starts from. ``paper``: D.2 exactly. ``cpu``:
    trains and evaluates Maze2D umaze in minutes on 2 cores (chosen by measurement, see
    docs/results/perf/perf.md). ``tiny``: tests. A method may replace one (DT's own
    ``paper`` preset: ``doctor_rl.methods.DTMethod.preset``); ``preset()`` asks it."""
    if name == "paper":
        config = TrainConfig(task=task)
    elif name == "cpu":
        # Measured here (docs/results/perf/perf.md): at width 128 bf16 is slower than fp32 and
        # dropout's random numbers are ~40% of a step, so fp32 without dropout; 5000
        # steps of batch 64 (~0.1 s each) keep the README's main job within 15 minutes.
        config = TrainConfig(
            task=task,
            batch_size=64,
            steps=5000,
            warmup_steps=500,
            runtime=RuntimeConfig(bf16=False, checkpoint_every=1000),
            model=ModelConfig(width=128, heads=4, dropout=0.0, value_width=128),
        )
    elif name == "tiny":
        config = TrainConfig(
            task=task,
            context=4,
            batch_size=8,
            steps=6,
            warmup_steps=2,
            runtime=RuntimeConfig(bf16=False, checkpoint_every=3, log_every=1),
            model=ModelConfig(
                width=32, encoder_layers=1, decoder_layers=1, heads=2, dropout=0.1, value_width=32
            ),
        )
    else:
        raise ValueError(f"unknown preset '{name}' (paper, cpu, tiny)")
    config.method = method
    return config


def apply_overrides(config: TrainConfig, overrides: dict[str, Any]) -> TrainConfig:
    """``overrides``: TrainConfig fields, a ``model`` dict of ModelConfig fields, and
    runtime and experimental fields by their own names (``threads=1``, ``td_steps=3``),
    as the CLI and sweeps pass them."""
    overrides = dict(overrides)
    model_overrides = overrides.pop("model", None)
    runtime_overrides = {k: overrides.pop(k) for k in RUNTIME_FIELDS if k in overrides}
    research = {k: overrides.pop(k) for k in EXPERIMENTAL_FIELDS if k in overrides}
    config = dataclasses.replace(config, **overrides)
    if model_overrides:
        config.model = dataclasses.replace(config.model, **model_overrides)
    if runtime_overrides:
        config.runtime = dataclasses.replace(config.runtime, **runtime_overrides)
    if research:
        config.experimental = dataclasses.replace(config.experimental, **research)
    return config


PRESETS = ("paper", "cpu", "tiny")


def resume_fixed(config: TrainConfig) -> dict[str, Any]:
    """The settings a resumed run must share with the run it continues, by name
    (``runtime.device``); the step budget and RESUME_MAY_CHANGE are left out."""
    data = config.to_dict()
    runtime = data.pop("runtime")
    data.pop("steps")
    data.update({f"runtime.{k}": v for k, v in runtime.items() if k not in RESUME_MAY_CHANGE})
    data.update({f"experimental.{k}": v for k, v in data.pop("experimental").items()})
    return data


def config_differences(
    saved: TrainConfig, asked: TrainConfig, *, steps: bool = False, there: str = "there"
) -> str:
    """The fields of :func:`resume_fixed` in which ``saved`` and ``asked`` differ, as
    ``"field: a <there>, b asked; …"`` (empty when none); ``steps``: the step budget
    counts too (a finished benchmark cell's steps are its budget)."""
    before, now = resume_fixed(saved), resume_fixed(asked)
    if steps:
        before["steps"], now["steps"] = saved.steps, asked.steps
    return "; ".join(
        f"{k}: {before.get(k)!r} {there}, {now.get(k)!r} asked"
        for k in sorted(set(before) | set(now))
        if before.get(k) != now.get(k)
    )
