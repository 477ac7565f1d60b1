"""The emulated-CPU checks (benchmarks/data/emulation.py): a missing emulator, an unknown
CPU model and a check that cannot mean anything are refused in one line before any
build; where QEMU is installed, an emulated CPU shows the libraries its own features."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest
from benchmarks.data import emulation

from tests.data.test_recorded import _check_build_hashes


@pytest.fixture(autouse=True)
def _fresh_model_list() -> None:
    emulation.qemu_models.cache_clear()


def test_a_missing_emulator_is_refused_naming_how_to_install_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(emulation.shutil, "which", lambda name: None)
    with pytest.raises(SystemExit, match=r"--emulate-cpu: qemu-x86_64 is not on PATH.*qemu-user"):
        emulation.qemu_prefix("Haswell-noTSX")


def test_an_unknown_cpu_model_is_refused_naming_known_ones(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(emulation, "qemu_models", lambda: ("EPYC-Rome", "Haswell-noTSX"))
    assert emulation.qemu_prefix("Haswell-noTSX") == ["qemu-x86_64", "-cpu", "Haswell-noTSX"]
    with pytest.raises(SystemExit, match=r"no CPU model 'Haswel'.*Haswell-noTSX, EPYC-Rome"):
        emulation.qemu_prefix("Haswel")


@pytest.mark.parametrize("flag", ["--record", "--native"])
def test_the_hash_check_refuses_emulation_with_record_or_native(
    flag: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An emulated build checks a recorded portable hash; a first recording or a native
    build on an emulated CPU would record or compare the wrong thing."""
    check = _check_build_hashes()
    argv = ["check_build_hashes", "--minari", str(tmp_path), "--emulate-cpu", "Haswell-noTSX"]
    monkeypatch.setattr(sys, "argv", [*argv, flag])
    with pytest.raises(SystemExit, match="--emulate-cpu checks recorded portable hashes"):
        check.main()
    assert not any(tmp_path.iterdir())  # nothing was built


@pytest.mark.skipif(shutil.which("qemu-x86_64") is None, reason="QEMU user mode not installed")
def test_an_emulated_cpu_shows_its_own_features_to_the_libraries() -> None:
    """What makes the check mean something: on an emulated Haswell, NumPy and torch see
    AVX2 and no AVX-512, whatever this host has (about 30 s: torch loads emulated)."""
    seen = emulation.cpu_seen("Haswell-noTSX")
    assert "AVX2" in seen["numpy_features"] and "AVX512F" not in seen["numpy_features"]
    assert seen["torch_cpu_capability"] == "AVX2"
