"""Locomotion recipes on tiny budgets: the wiring, not the learning."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
from safetensors.torch import load_file

pytest.importorskip("stable_baselines3")

from doctor_rl.core.provenance import host_cpu
from doctor_rl.data.behaviour import (
    BEHAVIOUR_RECIPES,
    TRAIN_STEPS_PER_SECOND,
    BehaviourRecipe,
    BehaviourTrainer,
)
from doctor_rl.data.build import behaviour_trainer, build_dataset
from doctor_rl.data.loaders import load_minari
from doctor_rl.data.locomotion import COLLECT_STEPS_PER_SECOND, collect, estimated_seconds

# 4 chunks of one PPO rollout each (8 envs × 256 steps), 2 evaluation episodes.
TINY_PPO = dataclasses.replace(
    BEHAVIOUR_RECIPES["hopper"], total_timesteps=8192, checkpoint_every=2048, eval_episodes=2
)
TINY_SAC = dataclasses.replace(
    BEHAVIOUR_RECIPES["halfcheetah"],
    total_timesteps=600,
    checkpoint_every=200,
    eval_episodes=1,
    net_arch=(16, 16),
    hyperparameters={
        **BEHAVIOUR_RECIPES["halfcheetah"].hyperparameters,
        "learning_starts": 100,
        "buffer_size": 1000,
        "batch_size": 32,
    },
)


def _final_state(trainer: BehaviourTrainer) -> dict[str, np.ndarray]:
    latest = trainer.latest_chunk()
    assert latest is not None
    tensors = load_file(str(trainer.chunk_dir(latest) / "policy.safetensors"))
    return {k: v.numpy() for k, v in tensors.items()}


def _assert_same_training(a: BehaviourTrainer, b: BehaviourTrainer) -> None:
    left, right = _final_state(a), _final_state(b)
    assert left.keys() == right.keys()
    for key in left:
        np.testing.assert_array_equal(left[key], right[key], err_msg=key)

    def timeless(trainer: BehaviourTrainer) -> list[dict[str, float]]:
        return [{k: v for k, v in r.items() if k != "chunk_seconds"} for r in trainer.evaluations()]

    assert timeless(a) == timeless(b)
    last = a.recipe.num_chunks - 1
    for x, y in zip(a.learner_data(last), b.learner_data(last), strict=True):
        np.testing.assert_array_equal(x.observations, y.observations)
        np.testing.assert_array_equal(x.actions, y.actions)
        np.testing.assert_array_equal(x.rewards, y.rewards)


@pytest.mark.parametrize("recipe", [TINY_PPO, TINY_SAC], ids=["ppo", "sac"])
def test_resumed_training_equals_uninterrupted(tmp_path: Path, recipe: BehaviourRecipe) -> None:
    straight = BehaviourTrainer(recipe, seed=3, folder=tmp_path / "straight", progress=False)
    straight.train()
    cut = BehaviourTrainer(recipe, seed=3, folder=tmp_path / "cut", progress=False)
    cut.train(until_chunk=1)  # "interrupted" after two chunks
    assert cut.latest_chunk() == 1 and not cut.finished
    resumed = BehaviourTrainer(recipe, seed=3, folder=tmp_path / "cut", progress=False)
    resumed.train()
    assert resumed.finished
    _assert_same_training(straight, resumed)
    if recipe.algorithm == "sac":  # only the newest replay buffer is kept
        assert [p.parent.name for p in (tmp_path / "cut").rglob("replay.npz")] == ["chunk_0002"]


def test_learner_data_is_every_collected_step(tmp_path: Path) -> None:
    trainer = BehaviourTrainer(TINY_PPO, seed=0, folder=tmp_path / "b", progress=False)
    trainer.train(until_chunk=1)
    episodes = trainer.learner_data(1)
    assert sum(len(e) for e in episodes) == 2 * TINY_PPO.checkpoint_every
    for episode in episodes:
        assert episode.terminations[-1] != episode.truncations[-1]
        assert not episode.terminations[:-1].any() and not episode.truncations[:-1].any()
        # consecutive steps chain: the recorder stores raw (unnormalised) observations
        assert episode.observations.shape[1] == 11
    rewards = np.concatenate([e.rewards for e in episodes])
    assert np.isfinite(rewards).all() and rewards.std() > 0


def test_estimate_uses_the_runs_own_chunk_times(tmp_path: Path) -> None:
    trainer = BehaviourTrainer(TINY_PPO, seed=0, folder=tmp_path / "b", progress=False)
    collect_seconds = 5000 / COLLECT_STEPS_PER_SECOND
    fresh = TINY_PPO.total_timesteps / TRAIN_STEPS_PER_SECOND["ppo"]
    assert estimated_seconds(trainer, 5000) == pytest.approx(fresh + collect_seconds)
    trainer.train(until_chunk=0)
    # a slow first chunk: the estimate follows the run's measured pace, not the constant
    state_file = trainer.chunk_dir(0) / "state.json"
    state = json.loads(state_file.read_text())
    state["evaluation"]["chunk_seconds"] = 100.0
    state_file.write_text(json.dumps(state))
    chunks_left = TINY_PPO.num_chunks - 1
    assert estimated_seconds(trainer, 5000) == pytest.approx(chunks_left * 100.0 + collect_seconds)
    assert estimated_seconds(trainer, 0) == pytest.approx(chunks_left * 100.0)


def test_recipe_checks_and_folder_mismatch(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="multiple of PPO's rollout size"):
        BEHAVIOUR_RECIPES["hopper"].with_budget(10_000, 1000)
    BehaviourTrainer(TINY_PPO, seed=0, folder=tmp_path / "b", progress=False).train(until_chunk=0)
    other = dataclasses.replace(TINY_PPO, eval_episodes=3)
    with pytest.raises(ValueError, match="another recipe or seed"):
        BehaviourTrainer(other, seed=0, folder=tmp_path / "b", progress=False).train()


def test_resuming_with_other_package_versions_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """One agent trained on two MuJoCo versions would be neither's: refused, named."""
    from doctor_rl.data import recorded

    BehaviourTrainer(TINY_PPO, seed=0, folder=tmp_path / "b", progress=False).train(until_chunk=0)
    kept = json.loads((tmp_path / "b" / "versions.json").read_text())
    assert kept == recorded.installed_versions(recorded.packages_for("hopper-medium"))
    monkeypatch.setattr(
        recorded, "installed_versions", lambda packages=(): {**kept, "mujoco": "9.9.9"}
    )
    with pytest.raises(
        ValueError, match=re.escape(f"mujoco {kept['mujoco']} there, 9.9.9 installed")
    ):
        BehaviourTrainer(TINY_PPO, seed=0, folder=tmp_path / "b", progress=False).train()
    monkeypatch.undo()
    BehaviourTrainer(TINY_PPO, seed=0, folder=tmp_path / "b", progress=False).train(until_chunk=1)


def test_collect_gives_exact_steps_and_is_seeded() -> None:
    first = collect(None, "Hopper-v5", 700, seed=5, num_envs=4)
    again = collect(None, "Hopper-v5", 700, seed=5, num_envs=4)
    assert sum(len(e) for e in first) == 700
    assert first[-1].truncations[-1]
    for x, y in zip(first, again, strict=True):
        np.testing.assert_array_equal(x.actions, y.actions)
        np.testing.assert_array_equal(x.observations, y.observations)
    assert all(np.abs(e.actions).max() <= 1.0 for e in first)


def test_builds_follow_d4rl_definitions(minari_root: Path) -> None:
    budget = {"policy_steps": 8192, "checkpoint_every": 2048, "progress": False}
    replay = build_dataset("hopper-medium-replay", **budget)  # type: ignore[arg-type]
    recipe = replay.metadata["recipe"]
    behaviour = recipe["behaviour"]
    medium_chunk, expert_chunk = behaviour["medium_chunk"], behaviour["expert_chunk"]
    evaluations = [row["return_mean"] for row in behaviour["evaluations"]]
    assert len(evaluations) == 4
    # expert = the best saved policy; medium = the first checkpoint at ≥ 1/3 of its return
    assert evaluations[expert_chunk] == max(evaluations)
    assert evaluations[medium_chunk] >= evaluations[expert_chunk] / 3
    assert all(r < evaluations[expert_chunk] / 3 for r in evaluations[:medium_chunk])
    # medium-replay = exactly the learner's transitions of chunks 0 … medium
    trainer = behaviour_trainer("hopper", 0, 8192, 2048, progress=False)
    learner = trainer.learner_data(medium_chunk)
    assert replay.dataset.num_steps == (medium_chunk + 1) * 2048
    np.testing.assert_array_equal(
        replay.dataset.observations, np.concatenate([e.observations for e in learner])
    )
    np.testing.assert_array_equal(
        replay.dataset.actions, np.concatenate([e.actions for e in learner])
    )

    medium = build_dataset("hopper-medium", steps=1500, **budget)  # type: ignore[arg-type]
    expert = build_dataset("hopper-expert", steps=1500, **budget)  # type: ignore[arg-type]
    assert medium.metadata["recipe"]["policy"]["chunk"] == medium_chunk
    assert expert.metadata["recipe"]["policy"]["chunk"] == expert_chunk
    both = build_dataset("hopper-medium-expert", steps=3000, **budget)  # type: ignore[arg-type]
    assert both.dataset.num_steps == 3000
    np.testing.assert_array_equal(
        both.dataset.observations,
        np.concatenate([medium.dataset.observations, expert.dataset.observations]),
    )
    np.testing.assert_array_equal(
        both.dataset.rewards, np.concatenate([medium.dataset.rewards, expert.dataset.rewards])
    )
    random = build_dataset("hopper-random", steps=1000, progress=False)
    assert random.metadata["recipe"]["policy"] == "uniform random"

    # what is on disk is what was built, with the metadata a user needs to audit it
    loaded = load_minari("doctor-rl/hopper-medium-v0")
    assert loaded.content_hash() == medium.dataset.content_hash()
    meta = loaded.metadata["doctor_rl"]
    for key in (
        "recipe",
        "task",
        "label",
        "content_hash",
        "return_stats",
        "reference_scores",
        "code_version",
        "package_versions",
        "host_cpu",
        "build_seconds",
    ):
        assert key in meta, key
    assert meta["label"] == "D4RL-style (local)"
    assert meta["reference_scores"]["max"] == pytest.approx(3234.3)
    policy = meta["recipe"]["policy"]
    assert Path(policy["checkpoint"]).is_dir() and "eval_return_mean" in policy
    assert "stable-baselines3" in json.dumps(meta["package_versions"]).lower()
    assert meta["host_cpu"] == host_cpu() and "family" in meta["host_cpu"]
    with pytest.raises(ValueError, match="--steps does not apply"):
        build_dataset("hopper-medium-replay", steps=100, overwrite=True, **budget)  # type: ignore[arg-type]


def test_short_replay_is_every_transition_of_its_own_short_run(minari_root: Path) -> None:
    """The main job's dataset: the whole replay of a short behaviour run, trained in its
    own folder (never the full run's), deterministic from the seed."""
    budget = {"policy_steps": 4096, "checkpoint_every": 2048, "progress": False}
    built = build_dataset("hopper-short-replay", **budget)  # type: ignore[arg-type]
    recipe = built.metadata["recipe"]
    assert recipe["kind"] == "short-replay" and recipe["chunks"] == [0, 1]
    trainer = behaviour_trainer("hopper", 0, 4096, 2048, progress=False)
    assert Path(recipe["behaviour"]["folder"]) == trainer.folder
    assert trainer.folder.name == "hopper-seed0-budget4096-every2048"
    assert built.dataset.num_steps == 4096
    learner = trainer.learner_data(1)
    np.testing.assert_array_equal(
        built.dataset.actions, np.concatenate([e.actions for e in learner])
    )
    again = build_dataset("hopper-short-replay", overwrite=True, **budget)  # type: ignore[arg-type]
    assert again.dataset.content_hash() == built.dataset.content_hash()
    with pytest.raises(ValueError, match="--steps does not apply"):
        build_dataset("hopper-short-replay", steps=100, overwrite=True, **budget)  # type: ignore[arg-type]


def test_behaviour_training_gives_back_the_callers_thread_count(tmp_path: Path) -> None:
    """It trains at one thread; the main job trained Doctor at one thread after it."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        BehaviourTrainer(TINY_PPO, seed=0, folder=tmp_path / "b", progress=False).train(
            until_chunk=0
        )
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
