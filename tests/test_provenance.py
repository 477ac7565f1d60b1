"""Provenance: the code version a result records."""

import pytest

from doctor_rl.core import provenance


def test_code_version_is_the_one_read_when_the_process_started(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A sweep runs for hours while the checkout moves on; its results must record the
    commit it loaded, not a later one (seen: cells of a sweep started at one commit
    recorded the commits made while it ran)."""
    answers = {"rev-parse": "aaaaaaaaaaaa", "status": ""}
    monkeypatch.setattr(provenance, "_git", lambda *args: answers[args[0]])
    provenance.code_version.cache_clear()
    try:
        first = provenance.code_version()
        answers.update({"rev-parse": "bbbbbbbbbbbb", "status": " M src/doctor_rl/x.py"})
        assert provenance.code_version() == first
        assert first.endswith("+gaaaaaaaaaaaa")
    finally:
        provenance.code_version.cache_clear()
