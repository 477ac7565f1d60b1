"""Does the return token stay in the range the model was trained on? Bounded vs not.

    python -m benchmarks.diagnostics.return_token RUN [RUN …] [--targets 0.25,0.5,0.75,1,1.5,2]
        [--episodes 5] [--num-candidates 64] [--out docs/results/diagnostics/return_token/return_token.json]

For each run (trained with its own γ) and each target (a multiple of the data's best
return, in the run's token units), plays ``--episodes`` whole episodes twice: with the
token kept in ``[min, max(max, R_0)]`` of the training data's return-to-go (the
default, ``ReturnToken.bounds``) and with the bound switched off (what
versions before 0.2 did). Records, per run and variant, the scaled token's range over
every step, the share of steps whose token lies outside that range, and the achieved
return per target (the same seeds in both variants, so the difference is the bound's).
Writes the JSON and a Markdown table beside it.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

import doctor_rl
from benchmarks.diagnostics.common import write_run_result
from doctor_rl.core.files import write_text_atomic
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.evaluate import evaluate_targets


class _TokenRecorder:
    """The agent as :func:`evaluate_targets` sees it, except that its policy records the
    return token after every step (and, ``bounded=False``, runs without the bound)."""

    def __init__(self, agent: Any, bounded: bool):
        self._agent, self._bounded = agent, bounded
        self.tokens: list[np.ndarray] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self._agent, name)

    def batched_policy(self, targets: np.ndarray, double_check: Any = None, seed: int = 0) -> Any:
        policy = self._agent.batched_policy(targets, double_check, seed)
        if not self._bounded:
            policy.token_bounds = None
        self.tokens = [policy.current_targets.copy()]
        observe = policy.observe

        def recording_observe(rewards: np.ndarray) -> None:
            observe(rewards)
            self.tokens.append(policy.current_targets.copy())

        policy.observe = recording_observe
        return policy


def play(
    agent: Any, targets: np.ndarray, episodes: int, check: DoubleCheckConfig, bounded: bool
) -> dict[str, Any]:
    """The evaluation protocol (``evaluate_targets``: env ``j`` of a target seeded ``j``),
    with the token recorded; steps after an episode's end are NaN."""
    recorder = _TokenRecorder(agent, bounded)
    results = evaluate_targets(recorder, list(targets), episodes, seed=0, double_check=check)
    tokens = np.array(recorder.tokens)  # (steps + 1, E)
    lengths = np.concatenate([r.lengths for r in results])
    tokens[np.arange(len(tokens))[:, None] > lengths[None, :]] = np.nan
    return {
        "tokens": tokens,
        "achieved": np.concatenate([r.discounted_returns for r in results]),
        "returns": np.concatenate([r.returns for r in results]),
        "normalized": np.concatenate([r.normalized for r in results]),
    }


def summarise(
    agent: Any, targets: np.ndarray, episodes: int, played: dict[str, Any]
) -> dict[str, Any]:
    norm = agent.normalization
    scale = norm.return_scale
    tokens = played["tokens"]
    wanted = np.repeat(targets, episodes)
    low, high = norm.token.bounds(wanted) or (None, None)
    assert low is not None and high is not None
    valid = ~np.isnan(tokens)
    outside = valid & ((tokens < low[None] - 1e-9) | (tokens > high[None] + 1e-9))
    span = norm.dataset_return_max - norm.dataset_return_min
    per_target = []
    for i, target in enumerate(targets):
        part = played["achieved"][i * episodes : (i + 1) * episodes]
        episode = slice(i * episodes, (i + 1) * episodes)
        per_target.append(
            {
                "target": round(float(target), 3),
                "achieved_mean": round(float(part.mean()), 3),
                "achieved_std": round(float(part.std()), 3),
                "episode_return_mean": round(float(played["returns"][episode].mean()), 1),
                "normalized_mean": round(float(played["normalized"][episode].mean()), 1),
                "abs_error_over_range": round(float(abs(part.mean() - target) / span), 4),
            }
        )
    inside = [
        r["abs_error_over_range"] for r in per_target if r["target"] <= norm.dataset_return_max
    ]
    return {
        "scaled_token_min": round(float(np.nanmin(tokens) / scale), 3),
        "scaled_token_max": round(float(np.nanmax(tokens) / scale), 3),
        "scaled_training_range": [
            round(float(norm.return_token_min or 0) / scale, 3),
            round(float(norm.return_token_max or 0) / scale, 3),
        ],
        "share_of_steps_outside": round(float(outside.sum() / valid.sum()), 4),
        "steps": int(valid.sum()),
        "mean_abs_error_inside_support": round(float(np.mean(inside)), 4) if inside else None,
        "targets": per_target,
    }


def markdown(results: list[dict[str, Any]], command: str) -> str:
    lines = [
        "# The return token over whole episodes: bounded vs not",
        "",
        f"Command: `{command}`",
        "",
        "Scaled token = token / the run's return scale (training tokens lie in the 'training range'). "
        "'Outside' = share of all evaluation steps whose token is outside "
        "[min, max(max, R_0)] of the training data's return-to-go. Error = mean over the targets "
        "inside the data's support of |achieved − target| / the data's return range "
        "(achieved and target in the run's token units, γ-discounted).",
        "",
        "| run | method | γ | token bound | scaled token min / max | training range | outside | error inside |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        for name, v in r["variants"].items():
            lines.append(
                f"| {r['run']} | {r['method']} | {r['discount']} | {name} | "
                f"{v['scaled_token_min']} / {v['scaled_token_max']} | "
                f"{v['scaled_training_range'][0]} … {v['scaled_training_range'][1]} | "
                f"{100 * v['share_of_steps_outside']:.1f}% | {v['mean_abs_error_inside_support']} |"
            )
    lines += [
        "",
        "Achieved per target, in the run's token units (mean ± std over the episodes), with "
        "the undiscounted episode return and the normalised score (D4RL reference):",
        "",
    ]
    for r in results:
        for name, v in r["variants"].items():
            cells = ", ".join(
                f"{t['target']:g} → {t['achieved_mean']:g} ± {t['achieved_std']:g} "
                f"(episode return {t['episode_return_mean']:g}, score {t['normalized_mean']:g})"
                for t in v["targets"]
            )
            lines.append(f"- {r['run']} ({r['method']}, γ {r['discount']}, {name}): {cells}")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--targets", default="0.25,0.5,0.75,1,1.5,2")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--num-candidates", type=int, default=64)
    parser.add_argument("--out", default="docs/results/diagnostics/return_token/return_token.json")
    args = parser.parse_args()
    started = time.perf_counter()
    fractions = np.array([float(x) for x in args.targets.split(",")])
    results = []
    agent = None
    for run in args.runs:
        agent = doctor_rl.load(run)
        targets = fractions * agent.normalization.dataset_return_max
        check = DoubleCheckConfig(num_candidates=args.num_candidates)
        variants = {}
        for bounded in (True, False):
            played = play(agent, targets, args.episodes, check, bounded)
            variants["bounded" if bounded else "none"] = summarise(
                agent, targets, args.episodes, played
            )
            print(
                run,
                "bounded" if bounded else "none",
                variants["bounded" if bounded else "none"]["share_of_steps_outside"],
                flush=True,
            )
        results.append(
            {
                "run": Path(run).name,
                "method": agent.config.method,
                "discount": agent.config.discount,
                "dataset": agent.dataset_record.get("content_hash"),
                "seed": agent.config.seed,
                "config": agent.config.to_dict(),
                "variants": variants,
            }
        )
    assert agent is not None
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_run_result(
        args.out,
        ",".join(args.runs),
        agent,
        started,
        episodes=args.episodes,
        target_fractions=fractions.tolist(),
        results=results,
    )
    command = "python -m benchmarks.diagnostics.return_token " + " ".join(
        [
            *args.runs,
            "--targets",
            args.targets,
            "--episodes",
            str(args.episodes),
            "--num-candidates",
            str(args.num_candidates),
            "--out",
            args.out,
        ]
    )
    write_text_atomic(Path(args.out).with_suffix(".md"), markdown(results, command))


if __name__ == "__main__":
    main()
