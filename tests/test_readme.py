"""The README's two commands are what a newcomer pastes; CI must run the same test command."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands() -> list[str]:
    blocks = re.findall(r"```bash\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
    return [block.strip() for block in blocks[:2]]


def test_readme_has_main_job_and_test_command() -> None:
    main_job, tests = _readme_commands()
    assert "pip install" in main_job and "doctor-rl" in main_job
    assert "pip install" in tests and "pytest" in tests


def test_ci_runs_the_readme_test_command_verbatim() -> None:
    _, tests = _readme_commands()
    ci_lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert tests in ci_lines


def test_the_readme_skill_dial_snippet_runs_as_printed(
    tmp_path: Path, minari_root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """On a tiny run of the main job's task, at the path the main job writes."""
    pytest.importorskip("stable_baselines3")
    from doctor_rl.data.build import build_dataset
    from doctor_rl.experiments.quickstart import DEFAULT_TASK
    from doctor_rl.methods import preset
    from doctor_rl.train import Trainer

    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
    snippet = next(b for b in blocks if 'doctor_rl.load("runs/quickstart/run")' in b)
    data = build_dataset(DEFAULT_TASK, policy_steps=2048, checkpoint_every=2048, progress=False)
    monkeypatch.chdir(tmp_path)
    Trainer(
        preset("tiny", task=DEFAULT_TASK),
        Path("runs/quickstart/run"),
        dataset=data.dataset,
        progress=False,
    ).train()
    printed: list[str] = []
    exec(compile(snippet, "README.md", "exec"), {"print": printed.append})
    assert len(printed) == 1 and printed[0].startswith("asked for 800, got ")
