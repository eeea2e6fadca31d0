"""ssr.core.provenance.git_commit: the commit, or 'unknown' said aloud when git does not answer."""
import re
from subprocess import TimeoutExpired

import pytest

from ssr.core import provenance


@pytest.mark.slow   # runs git
def test_the_checkouts_commit():
    assert re.fullmatch(r"[0-9a-f]{40}(\+dirty)?", provenance.git_commit())


def test_a_git_that_does_not_answer_is_unknown_with_a_warning(monkeypatch):
    def slow(*args):
        raise TimeoutExpired(["git", *args], provenance.GIT_TIMEOUT_S)
    monkeypatch.setattr(provenance, "_git", slow)
    with pytest.warns(UserWarning, match="git did not answer"):
        assert provenance.git_commit() == "unknown"


def test_outside_git_is_unknown_quietly(monkeypatch, recwarn):
    def missing(*args):
        raise FileNotFoundError("git")
    monkeypatch.setattr(provenance, "_git", missing)
    assert provenance.git_commit() == "unknown" and not recwarn.list
