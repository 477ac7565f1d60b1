"""Does Doctor's value head rank the candidate actions of one state?

    python -m benchmarks.diagnostics.value_ranking RUN [--states 6] [--num-candidates 16]
        [--window-fraction 0.5] [--target T] [--out docs/results/diagnostics/value_ranking.json]

The double check assumes that, from one state, the candidate whose q is closest to
the target is the one that reaches it. This script measures that directly on a
trained run (MuJoCo locomotion tasks, whose state can be restored): one episode is
played with the double check (N candidates, δ = fraction × data max, target T, default
the data's best return); at several steps t it branches: every candidate action of
that step is executed from the same simulator state and history, and each branch is
then played to the episode's end with the run's own policy at the same target
(N = 1: no double check). Per branching state it reports the Spearman correlation
between the candidates' q and their realised return from t (rewards from t on,
discounted by the run's γ as its q and return tokens are; with γ < 1 a branch stops
once γ^k < ``--tail``), and
how much the realised returns of the candidates differ at all.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

import doctor_rl
from benchmarks.paths import command_line
from doctor_rl.core.files import write_json
from doctor_rl.core.provenance import code_version
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.envs import make_env
from doctor_rl.experiments import controls  # noqa: F401  (registers the "shifted" windows)
from doctor_rl.history import ReturnConditionedHistory


def set_history(policy: ReturnConditionedHistory, history: tuple, rows: int) -> None:
    """Give ``policy`` (E = rows) a one-environment history, every row alike."""
    t, states, actions, targets = history
    policy.t = t
    policy.states = [np.repeat(s, rows, axis=0) for s in states]
    policy.actions = [np.repeat(a, rows, axis=0) for a in actions]
    policy.targets = [np.repeat(r, rows, axis=0) for r in targets]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("--states", type=int, default=6)
    parser.add_argument("--num-candidates", type=int, default=16)
    parser.add_argument("--window-fraction", type=float, default=0.5)
    parser.add_argument("--target", type=float, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--bf16", action=argparse.BooleanOptionalAction, default=False)
    parser.add_argument("--candidate-history", choices=["current", "shifted"], default="current")
    parser.add_argument(
        "--tail",
        type=float,
        default=1e-3,
        help="with γ < 1, stop a branch once γ^k falls below this (its rest is negligible)",
    )
    parser.add_argument("--out", default="docs/results/diagnostics/value_ranking.json")
    args = parser.parse_args()
    started = time.perf_counter()
    agent = doctor_rl.load(args.run)
    if agent.task.family != "locomotion":
        sys.exit("value_ranking: needs a MuJoCo locomotion task (its state is restored)")
    norm = agent.normalization
    target = args.target if args.target is not None else norm.dataset_return_max
    n = args.num_candidates
    check = DoubleCheckConfig(
        num_candidates=n,
        return_window_fraction=args.window_fraction,
        bf16=args.bf16,
        candidate_history=args.candidate_history,
    )
    single = DoubleCheckConfig(num_candidates=1, values=False)  # the follow-up policy
    main_env = make_env(agent.task)
    branch_envs = [make_env(agent.task) for _ in range(n)]
    horizon = agent.task.max_episode_steps
    policy = agent.batched_policy(np.array([target]), check, seed=args.seed)
    obs, _ = main_env.reset(seed=args.seed)
    # Branch at evenly spaced steps of the first 300 (Hopper episodes may end early).
    branch_steps = set(np.linspace(10, 300, args.states).astype(int).tolist())
    rows = []
    for t in range(horizon):
        sim = main_env.unwrapped
        qpos, qvel = sim.data.qpos.copy(), sim.data.qvel.copy()  # type: ignore[attr-defined]
        branch = t in branch_steps
        if branch:  # the history before this step's act, for the branches
            before = copy.deepcopy((policy.t, policy.states, policy.actions, policy.targets))
        action = policy.act(obs[None])[0]
        if branch:
            cands = policy.last_candidates
            q, actions = cands["q"][0], cands["actions"][0]
            follow = agent.batched_policy(np.full(n, target), single, seed=args.seed)
            set_history(follow, before, n)
            follow.states.append(np.repeat(obs[None].astype(np.float32), n, axis=0))
            follow.actions.append(actions.astype(np.float32))
            realised = np.zeros(n)
            alive = np.ones(n, dtype=bool)
            branch_obs = np.zeros((n, obs.shape[0]))
            for i, env in enumerate(branch_envs):
                env.reset(seed=args.seed)
                env.unwrapped.set_state(qpos, qvel)  # type: ignore[attr-defined]
                branch_obs[i], reward, terminated, _, _ = env.step(actions[i])
                realised[i] += reward
                alive[i] = not terminated
            rewards = realised.copy()
            weight = 1.0  # γ^(k) of the k-th step after t (the run's γ, as q's target)
            for _ in range(t + 1, horizon):
                follow.observe(rewards)
                if not alive.any() or weight < args.tail:
                    break
                next_actions = follow.act(branch_obs)
                rewards = np.zeros(n)
                for i, env in enumerate(branch_envs):
                    if alive[i]:
                        branch_obs[i], rewards[i], terminated, _, _ = env.step(next_actions[i])
                        alive[i] = not terminated
                weight *= agent.config.discount
                realised += weight * rewards
            rho = float(spearmanr(q, realised).statistic)
            rows.append(
                {
                    "step": t,
                    "target_at_step": float(before[3][-1][0]),
                    "q": q.tolist(),
                    "candidate_returns": cands["returns"][0].tolist(),
                    "realised_return_from_step": realised.tolist(),
                    "spearman_q_realised": rho,
                    "spearman_candidate_return_realised": float(
                        spearmanr(cands["returns"][0], realised).statistic
                    ),
                    "realised_std": float(realised.std()),
                    "q_std": float(q.std()),
                    "chosen": int(cands["chosen"][0]),
                }
            )
            print(
                f"t={t}: spearman(q, realised) {rho:+.2f}, realised "
                f"{realised.mean():.0f} ± {realised.std():.0f}, q {q.mean():.0f} ± {q.std():.0f}",
                flush=True,
            )
        obs, reward, terminated, truncated, _ = main_env.step(action)
        policy.observe(np.array([reward]))
        if terminated or truncated or t >= max(branch_steps):
            break
    rhos = [r["spearman_q_realised"] for r in rows if np.isfinite(r["spearman_q_realised"])]
    result = {
        "command": command_line(),
        "run": str(args.run),
        "task": agent.task.name,
        "dataset": agent.dataset_record,
        "config": agent.config.to_dict(),
        "num_candidates": n,
        "window_fraction": args.window_fraction,
        "candidate_history": args.candidate_history,
        "tail": args.tail,
        "target": target,
        "seed": args.seed,
        "mean_spearman_q_realised": float(np.mean(rhos)) if rhos else float("nan"),
        "states": rows,
        "code_version": code_version(),
        "wall_s": round(time.perf_counter() - started, 1),
    }
    write_json(Path(args.out), result)
    print(
        f"mean spearman(q, realised) over {len(rhos)} states: {result['mean_spearman_q_realised']:+.2f}"
    )


if __name__ == "__main__":
    main()
