"""How well does a trained run predict the data's actions in the view it acts with?

For each run folder, draws the same windows of its training data (its own sampler,
seed ``--seed``) and measures the mean squared error of the predicted action a_t at
every window position t, each from what acting at t sees: returns-to-go and states up
to t, actions before t (the masked models: ``model.inference_view(K, t)``; DT: its
causal output at the state token s_t). Acting reads position K − 1 once an episode
is K steps old. The same error with every window's return tokens replaced by another
window's says how much the prediction uses the return it is conditioned on; the error
on the windows of the data's best 10% of episodes, how well it imitates what a policy
asked for the best return should do. Every checkpoint the run kept is measured, so a curve shows whether a
method is still learning its actions. One JSON file with a row per checkpoint.

    python -m benchmarks.diagnostics.action_fit --out docs/results/diagnostics/action_fit/hopper-mr_20k.json \\
        RUN_DT RUN_MTM RUN_DOCTOR
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.paths import command_line
from doctor_rl.agent import load
from doctor_rl.core.files import write_json
from doctor_rl.core.provenance import code_version
from doctor_rl.data.loaders import load as load_dataset
from doctor_rl.data.sampler import WindowSampler
from doctor_rl.doctor.model import inference_view
from doctor_rl.train import batch_to_tensors


@torch.no_grad()
def position_errors(model: torch.nn.Module, batch: dict[str, torch.Tensor]) -> np.ndarray:
    """Mean squared action error (over valid windows and action dimensions) at each
    window position, each predicted from the acting view at that position."""
    returns, states = batch["returns_to_go"], batch["states"]
    actions, timesteps = batch["actions"], batch["timesteps"]
    valid = batch["mask"].float()
    context = states.shape[1]
    transformer = getattr(model, "transformer", None)
    if transformer is None:  # DT: every position's prediction from one causal pass
        predicted = model(returns, states, actions, timesteps)
    else:
        predicted = torch.stack(
            [
                transformer(
                    returns,
                    states,
                    actions,
                    timesteps,
                    torch.from_numpy(inference_view(context, t)),
                )["actions"][:, t]
                for t in range(context)
            ],
            dim=1,
        )
    error = (predicted.float() - actions).square().mean(-1)  # (B, K)
    return ((error * valid).sum(0) / valid.sum(0).clamp(min=1)).numpy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="Run folders.")
    parser.add_argument("--windows", type=int, default=4096)
    parser.add_argument("--seed", type=int, default=123)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    started = time.perf_counter()
    torch.set_num_threads(1)
    rows, datasets, configs = [], {}, {}
    for run in args.runs:
        first = load(run)
        config = first.config
        spec = config.dataset or config.task
        dataset = load_dataset(spec, task=config.task)
        context = config.resolved_context()
        sampler = WindowSampler(dataset, context, seed=args.seed, return_discount=config.discount)
        drawn = sampler.sample(args.windows)
        batch = batch_to_tensors(drawn, first.normalization)
        # The windows of the best episodes (top 10% by return): what a policy asked for the
        # data's best return should imitate.
        episode_returns = sampler.returns_to_go[dataset.episode_starts[:-1]]
        best = episode_returns[drawn["episode_index"]] >= np.quantile(episode_returns, 0.9)
        # The same windows, each with the return tokens of another (a fixed permutation):
        # how much of the fit comes from the return the action is conditioned on.
        order = torch.from_numpy(np.random.default_rng(args.seed).permutation(args.windows))
        shuffled_batch = {**batch, "returns_to_go": batch["returns_to_go"][order]}
        datasets[str(run)] = first.dataset_record
        configs[str(run)] = config.to_dict()
        kept = sorted((run / "checkpoints").glob("step_*"))
        for checkpoint in (c for c in kept if (c / "state.json").is_file()):
            agent = load(checkpoint)
            errors = position_errors(agent.model, batch)
            shuffled = position_errors(agent.model, shuffled_batch)
            top = position_errors(
                agent.model, {k: v[torch.from_numpy(best)] for k, v in batch.items()}
            )
            rows.append(
                {
                    "run": str(run),
                    "method": config.method,
                    "seed": config.seed,
                    "checkpoint": checkpoint.name,
                    "step": int(checkpoint.name.split("_")[-1]),
                    "mse_by_position": [round(float(e), 6) for e in errors],
                    "mse_acting": round(float(errors[-1]), 6),
                    "mse_acting_shuffled_returns": round(float(shuffled[-1]), 6),
                    "mse_acting_top10_episodes": round(float(top[-1]), 6),
                    "top10_windows": int(best.sum()),
                }
            )
            print(
                f"{config.method} {checkpoint.name}: acting-view action MSE {errors[-1]:.4f}, "
                f"with another window's returns {shuffled[-1]:.4f}, best 10% of episodes "
                f"{top[-1]:.4f}"
            )
    write_json(
        args.out,
        {
            "command": command_line(),
            "windows": args.windows,
            "window_seed": args.seed,
            "rows": rows,
            "datasets": datasets,
            "configs": configs,
            "code_version": code_version(),
            "wall_s": round(time.perf_counter() - started, 1),
        },
    )


if __name__ == "__main__":
    main()
