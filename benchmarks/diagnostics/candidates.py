"""Do the double check's candidates differ, and does q rank them? (METHOD.md §5; issue 38
items 3–4.)

    python -m benchmarks.diagnostics.candidates RUN [--fractions 0.05,0.25,0.5,1.0]
        [--histories current,shifted] [--targets 0.5,1.5] [--states 10]
        [--num-candidates 16] [--out docs/results/diagnostics/candidates.json]

For every δ (a fraction of the data's best return), kind of candidate window
(``current``: only the current return token differs; ``shifted``: every return token of
the window moves with the candidate, which at γ = 1 is the released code's "replace every
return token" up to the offsets the rewards put between them) and target (a multiple of
the data's best return: 0.5 inside the support, 1.5 beyond it), episodes are played with
the double check (alignment mode) from seed 0 on, and at ``--states`` evenly spaced
steps the state is branched: every candidate action of that step is executed from the
same simulator state and history, and each branch is played to the episode's end by the
run's policy with one candidate (no double check) at the same target. Per state:

- the candidates' action spread (std over the N candidates, mean over action dims);
- the spread of their realised returns from that step (std, and (max − min) / |mean|);
- Spearman's ρ between their q and their realised returns.

Per setting, the means over states; the ranking is averaged over the states whose
realised returns differ by at least ``--min-spread`` (5%) of their mean, as the
issue's bar asks, and their count is given. Locomotion only (the state is restored).
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import doctor_rl
from benchmarks.diagnostics.common import floats
from benchmarks.diagnostics.value_ranking import set_history
from benchmarks.paths import command_line
from doctor_rl.core.files import write_json
from doctor_rl.core.provenance import code_version
from doctor_rl.core.stats import spearman
from doctor_rl.doctor.double_check import DoubleCheckConfig
from doctor_rl.envs import make_env
from doctor_rl.experiments import controls  # noqa: F401  (registers the "shifted" windows)


def branch(
    agent: Any,
    policy: Any,
    env: Any,
    obs: np.ndarray,
    before: tuple,
    target: float,
    branch_envs: list[Any],
    seed: int,
) -> dict[str, Any]:
    """Execute every candidate of the step just acted from the saved state, and play each
    branch to its end with the single-candidate policy; the row of this state."""
    cands = policy.last_candidates
    q, actions = cands["q"][0], cands["actions"][0]
    n = q.shape[0]
    sim = env.unwrapped
    qpos, qvel = sim.data.qpos.copy(), sim.data.qvel.copy()
    single = DoubleCheckConfig(num_candidates=1, values=False)
    follow = agent.batched_policy(np.full(n, target), single, seed=seed)
    set_history(follow, before, n)
    follow.states.append(np.repeat(obs[None].astype(np.float32), n, axis=0))
    follow.actions.append(actions.astype(np.float32))
    realised, alive = np.zeros(n), np.ones(n, dtype=bool)
    branch_obs = np.zeros((n, obs.shape[0]))
    for i, other in enumerate(branch_envs):
        other.reset(seed=seed)
        other.unwrapped.set_state(qpos, qvel)
        branch_obs[i], realised[i], terminated, _, _ = other.step(actions[i])
        alive[i] = not terminated
    rewards, weight = realised.copy(), 1.0
    for _ in range(policy.t + 1, agent.task.max_episode_steps):
        follow.observe(rewards)
        if not alive.any():
            break
        next_actions = follow.act(branch_obs, alive)
        rewards = np.zeros(n)
        for i, other in enumerate(branch_envs):
            if alive[i]:
                branch_obs[i], rewards[i], terminated, truncated, _ = other.step(next_actions[i])
                alive[i] = not (terminated or truncated)
        weight *= agent.config.discount
        realised += weight * rewards
    mean = float(realised.mean())
    return {
        "action_spread": float(actions.std(axis=0).mean()),
        "realised_std": float(realised.std()),
        "realised_relative_range": float(np.ptp(realised) / max(abs(mean), 1e-9)),
        "realised_mean": mean,
        "spearman_q_realised": spearman(q, realised),
        "q_std": float(q.std()),
    }


def measure(agent: Any, check: DoubleCheckConfig, target: float, states: int) -> list[dict]:
    """``states`` branched states of double-check episodes aiming at ``target`` (seed 0,
    1, … until enough were seen; branch points at step 5 and every ``300 // states``
    steps after it)."""
    n = check.num_candidates
    branch_envs = [make_env(agent.task) for _ in range(n)]
    env = make_env(agent.task)
    rows: list[dict] = []
    stride = max(1, 300 // states)
    seed = 0
    while len(rows) < states and seed < 20:
        policy = agent.batched_policy(np.array([target]), check, seed=seed)
        obs, _ = env.reset(seed=seed)
        for t in range(agent.task.max_episode_steps):
            at = t >= 5 and (t - 5) % stride == 0 and len(rows) < states
            if at:
                before = copy.deepcopy((policy.t, policy.states, policy.actions, policy.targets))
            action = policy.act(obs[None])[0]
            if at:  # (the branches run in environments of their own)
                row = branch(agent, policy, env, obs, before, target, branch_envs, seed)
                rows.append({"episode_seed": seed, "step": t, **row})
            obs, reward, terminated, truncated, _ = env.step(action)
            policy.observe(np.array([reward]))
            if terminated or truncated:
                break
        seed += 1
    return rows


def summary(rows: list[dict], min_spread: float) -> dict[str, Any]:
    if not rows:
        return {"states": 0, "ranking_states": 0}
    ranked = [
        r["spearman_q_realised"]
        for r in rows
        if r["realised_relative_range"] >= min_spread and np.isfinite(r["spearman_q_realised"])
    ]
    return {
        "states": len(rows),
        "action_spread": float(np.mean([r["action_spread"] for r in rows])),
        "realised_std": float(np.mean([r["realised_std"] for r in rows])),
        "realised_relative_range": float(np.mean([r["realised_relative_range"] for r in rows])),
        # null, not NaN, when no state qualifies: the file stays strict JSON.
        "ranking_spearman": float(np.mean(ranked)) if ranked else None,
        "ranking_states": len(ranked),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("--fractions", default="0.05,0.25,0.5,1.0")
    parser.add_argument("--histories", default="current,shifted")
    parser.add_argument("--targets", default="0.5,1.5")
    parser.add_argument("--states", type=int, default=10)
    parser.add_argument("--num-candidates", type=int, default=16)
    parser.add_argument("--min-spread", type=float, default=0.05)
    parser.add_argument("--out", default="docs/results/diagnostics/candidates.json")
    args = parser.parse_args()
    started = time.perf_counter()
    agent = doctor_rl.load(args.run)
    if agent.task.family != "locomotion":
        sys.exit("candidates: needs a MuJoCo locomotion task (its state is restored)")
    best = agent.normalization.dataset_return_max
    settings = []
    for fraction in floats(args.fractions):
        for history in args.histories.split(","):
            for factor in floats(args.targets):
                check = DoubleCheckConfig(
                    num_candidates=args.num_candidates,
                    return_window_fraction=fraction,
                    candidate_history=history,
                )
                rows = measure(agent, check, factor * best, args.states)
                setting = {
                    "window_fraction": fraction,
                    "candidate_history": history,
                    "target_factor": factor,
                    "target": factor * best,
                    **summary(rows, args.min_spread),
                    "rows": rows,
                }
                settings.append(setting)
                print({k: v for k, v in setting.items() if k != "rows"}, flush=True)
                write_json(
                    Path(args.out),
                    {
                        "command": command_line(),
                        "run": str(args.run),
                        "task": agent.task.name,
                        "dataset": agent.dataset_record,
                        "config": agent.config.to_dict(),
                        "num_candidates": args.num_candidates,
                        "min_spread": args.min_spread,
                        "data_best_return": best,
                        "settings": settings,
                        "code_version": code_version(),
                        "wall_s": round(time.perf_counter() - started, 1),
                    },
                )


if __name__ == "__main__":
    main()
