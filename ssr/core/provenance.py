"""Torch-free provenance helpers shared by checkpoints and records: file hashes and the git commit."""
from __future__ import annotations

import hashlib
import os
import subprocess
import warnings
from functools import lru_cache
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]   # ssr/core/provenance.py -> the repository root
# git answers in milliseconds, but a low-priority process on a loaded machine waited over 5 s
# (two TransporterNet sidecars said "unknown", 2026-12-22).
GIT_TIMEOUT_S = 120


def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=GIT_TIMEOUT_S).stdout.strip()


def git_commit() -> str:
    """HEAD commit with '+dirty' when tracked files have changes; 'unknown' outside git, or with
    a warning when git does not answer within GIT_TIMEOUT_S (the commit is then not known)."""
    try:
        sha = _git("rev-parse", "HEAD")
        dirty = _git("status", "--porcelain", "--untracked-files=no")
        return (sha or "unknown") + ("+dirty" if dirty else "")
    except subprocess.TimeoutExpired:
        warnings.warn(f"git did not answer within {GIT_TIMEOUT_S} s: the commit is recorded as "
                      "'unknown'; note the commit by hand beside what this run writes", stacklevel=2)
        return "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


@lru_cache(maxsize=1)
def git_commit_cached() -> str:
    """:func:`git_commit` computed once per process (records are written many times per sweep)."""
    return git_commit()
