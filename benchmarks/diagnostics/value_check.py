"""Does q rank held-out states by the return they go on to get, at the position the
double check reads it? And how much does the TD term weigh in training?

    python -m benchmarks.diagnostics.value_check --task hopper-medium-replay
        [--cells none:1,reward:0.1,reward:1] [--steps 5000] [--seed 0]
        [--runs /work/runs/value_check] [--out docs/results/diagnostics/value_check]

METHOD.md §4 items 3–4. Each cell (``td_normalization:td_weight``, then optionally
``:td_steps=N``, ``:expectile=X``, ``:order_weight=W``, ``:order_noise=S``, e.g. ``return_std:1:td_steps=1000``) trains Doctor at the
``cpu`` preset on the task's data less a held-out tenth of its episodes (a seeded draw,
recorded), then measures:

- the value check at the acting position: for every step t of the held-out episodes,
  q of the data's action under the view acting uses (window position p = min(t, K − 1),
  the last K steps of history) against the realised return-to-go G_t in the run's own
  discount: Spearman's ρ, and mean |q − G| divided by the training data's return range;
- the TD term's share of the loss and of the gradient norm reaching the shared
  transformer (metrics.csv, mean over the last fifth of training);
- the offline score: 10 episodes at the data's best return with the double check as E1
  runs it (alignment, N = 16, the default δ).

A cell's run folder resumes; its JSON (``<task>_<cell>_<steps>.json``) is written when
it finishes, so a grid spans sessions. The table of every cell found is rewritten after
each one (``value_check_<task>.md``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.paths import command_line
from doctor_rl.core.files import write_json, write_text_atomic
from doctor_rl.core.provenance import code_version
from doctor_rl.data.dataset import EpisodeDataset
from doctor_rl.data.loaders import load
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.doctor.network import Doctor, value_errors
from doctor_rl.methods import preset
from doctor_rl.train import Trainer

HELD_OUT_FRACTION = 0.1
SPLIT_SEED = 12_345  # the held-out episodes do not depend on the training seed


def split(dataset: EpisodeDataset) -> tuple[EpisodeDataset, EpisodeDataset, list[int]]:
    """(training data, held-out data, held-out episode indices)."""
    rng = np.random.default_rng(SPLIT_SEED)
    count = max(1, round(HELD_OUT_FRACTION * dataset.num_episodes))
    held = sorted(int(i) for i in rng.choice(dataset.num_episodes, size=count, replace=False))
    kept = [i for i in range(dataset.num_episodes) if i not in set(held)]
    return dataset.select(kept, "training split"), dataset.select(held, "held out"), held


@torch.no_grad()
def acting_position_check(
    doctor: Doctor, data: EpisodeDataset, norm: Any, context: int, discount: float
) -> dict[str, float]:
    """q at the acting view of every step of ``data`` against its return-to-go."""
    steps = data.timesteps
    position = np.minimum(steps, context - 1)  # p = min(t, K − 1)
    index = np.arange(data.num_steps)
    rows = index[:, None] - position[:, None] + np.arange(context)[None, :]  # (T, K)
    valid = np.arange(context)[None, :] <= position[:, None]
    rows = np.where(valid, rows, 0)
    obs = torch.from_numpy(data.observations[rows].astype(np.float32))
    mask = torch.from_numpy(valid)
    states = norm.states(obs) * mask.unsqueeze(-1)
    actions = torch.from_numpy(data.actions[rows].astype(np.float32)) * mask.unsqueeze(-1)
    timesteps = torch.from_numpy(np.minimum(steps[rows], norm.max_timestep)) * mask
    doctor.eval()
    q = np.zeros(data.num_steps)
    for start in range(0, data.num_steps, 2048):
        part = slice(start, start + 2048)
        latents = doctor.transformer.value_latents(states[part], actions[part], timesteps[part])
        at = torch.from_numpy(position[part])
        picked = latents[torch.arange(latents.shape[0]), at]
        taken = torch.from_numpy(data.actions[index[part]].astype(np.float32))
        q[part] = doctor.value_head.q(picked, taken).double().numpy() * norm.return_scale
    realised = data.returns_to_go(discount).astype(np.float64)
    return value_errors(q, realised, norm) | {"steps": int(data.num_steps)}


def shares(run: Path) -> dict[str, float]:
    import csv

    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    tail = rows[-max(1, len(rows) // 5) :]
    return {
        key: float(np.mean([float(r[key]) for r in tail]))
        for key in ("td_share_loss", "td_share_grad", "td", "recon_action")
    }


CELL_EXTRAS = {"td_steps": int, "expectile": float, "order_weight": float, "order_noise": float}


def parse_cell(cell: str) -> tuple[str, str, dict[str, Any]]:
    """``unit:weight[:key=value …]`` → (unit, weight, {key: value}) for the keys of
    CELL_EXTRAS; anything else is refused, naming the cell and the allowed keys."""
    parts = cell.split(":")
    if len(parts) < 2:
        raise SystemExit(
            f"error: --cells {cell!r}: expected td_normalization:td_weight[:key=value]"
        )
    unit, weight, *rest = parts
    extras: dict[str, Any] = {}
    for item in rest:
        key, _, value = item.partition("=")
        if key not in CELL_EXTRAS or not value:
            raise SystemExit(
                f"error: --cells {cell!r}: {item!r} is not key=value with a key of "
                f"{sorted(CELL_EXTRAS)}"
            )
        extras[key] = CELL_EXTRAS[key](value)
    return unit, weight, extras


def cell_name(cell: str) -> str:
    """The cell as a file-name part: ``return_std:1:td_steps=20`` → ``return_std-1-td_steps20``."""
    return cell.replace(":", "-").replace("=", "")


def run_cell(args: argparse.Namespace, dataset: EpisodeDataset, cell: str) -> dict[str, Any]:
    from doctor_rl.agent import Agent
    from doctor_rl.evaluate import evaluate

    unit, weight, extras = parse_cell(cell)
    config = preset(
        "cpu",
        args.task,
        "doctor",
        steps=args.steps,
        seed=args.seed,
        td_normalization=unit,
        td_weight=float(weight),
        threads=1,
        **extras,
    )
    train, held, held_index = split(dataset)
    run = Path(args.runs) / args.task / f"{cell}_{args.steps}_s{args.seed}"
    started = time.perf_counter()
    trainer = Trainer(config, run, dataset=train, progress=False)
    if not (run / "train_summary.json").is_file():
        trainer.train(resume=(run / "config.json").is_file())
    train_s = time.perf_counter() - started
    agent = Agent.load(run)
    model = agent.model
    assert isinstance(model, Doctor)
    value = acting_position_check(
        model, held, agent.normalization, config.resolved_context(), config.discount
    )
    started = time.perf_counter()
    check = DoubleCheckConfig(num_candidates=16, mode="alignment")
    score = evaluate(agent, agent.normalization.dataset_return_max, 10, 0, check).payload
    return {
        "command": command_line(),
        "task": args.task,
        "cell": cell,
        "dataset": {
            "content_hash": dataset.content_hash(),
            "training_split_hash": train.content_hash(),
            "held_out_episodes": held_index,
            "split_seed": SPLIT_SEED,
        },
        "config": config.to_dict(),
        "seed": args.seed,
        "acting_position": value,
        "training": shares(run),
        "score": {k: score[k] for k in ("normalized_mean", "normalized_std", "return_mean")},
        "double_check": check.to_dict(),
        "code_version": code_version(),
        "train_s": round(train_s, 1),
        "eval_s": round(time.perf_counter() - started, 1),
    }


def table(out: Path, task: str) -> None:
    rows = []
    for path in sorted(out.glob(f"{task}_*.json")):
        r = json.loads(path.read_text())
        a, t, s = r["acting_position"], r["training"], r["score"]
        c = r["config"]
        rows.append(
            f"| {r['cell']} | {c.get('experimental', c).get('td_steps', 1)} | "
            f"{c['expectile'] or 'family'} | "
            f"{c['steps']} | {r['seed']} | {a['spearman']:.3f} | "
            f"{a['mean_abs_error_over_range']:.3f} | {t['td_share_loss']:.3g} | "
            f"{t['td_share_grad']:.3g} | {t['recon_action']:.4f} | "
            f"{s['normalized_mean']:.1f} ± {s['normalized_std']:.1f} |"
        )
    head = (
        f"# Value check and TD scale: {task}\n\n"
        "Made by `python -m benchmarks.diagnostics.value_check` (see its docstring; each "
        "row's JSON has its command, dataset hash, config and code version).\n\n"
        "| cell | td_steps | expectile | steps | seed | ρ(q, G) acting | "
        "mean abs(q − G) / range | TD share of loss | TD share of gradient | action recon | "
        "score |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    write_text_atomic(out / f"value_check_{task}.md", head + "\n".join(rows) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--cells", default="none:1,reward:0.1,reward:1")
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--runs", default="/work/runs/value_check")
    parser.add_argument("--out", default="docs/results/diagnostics/value_check")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    dataset = load(args.task)
    cells = args.cells.split(",")
    for cell in cells:
        parse_cell(cell)  # every cell checked before the first trains
    for cell in cells:
        path = out / f"{args.task}_{cell_name(cell)}_{args.steps}_s{args.seed}.json"
        if path.is_file():
            print(f"{path}: done already", flush=True)
            continue
        result = run_cell(args, dataset, cell)
        write_json(path, result)
        print(
            f"{cell}: {result['acting_position']} {result['training']} {result['score']}",
            flush=True,
        )
        table(out, args.task)


if __name__ == "__main__":
    main()
