"""Rules of the test suite itself: a test that starts a process is marked slow, so that
``make test-fast`` (``-m "not slow"``) stays in-process and quick."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent


def _starts_a_process(fn: ast.FunctionDef) -> bool:
    src = ast.unparse(fn)
    return "run_cli(" in src or "subprocess." in src


def _marked_slow(node: ast.AST) -> bool:
    return any("slow" in ast.unparse(d) for d in getattr(node, "decorator_list", []))


@pytest.mark.parametrize("path", sorted(TESTS.glob("test_*.py")), ids=lambda p: p.name)
def test_tests_that_start_a_process_are_marked_slow(path):
    tree = ast.parse(path.read_text())
    module_mark = any(isinstance(n, ast.Assign) and any(getattr(t, "id", "") == "pytestmark" for t in n.targets)
                      and "slow" in ast.unparse(n.value) for n in tree.body)
    unmarked = [fn.name for fn in tree.body if isinstance(fn, ast.FunctionDef) and fn.name.startswith("test_")
                and _starts_a_process(fn) and not _marked_slow(fn) and not module_mark]
    assert not unmarked, f"{path.name}: mark these @pytest.mark.slow (they start a process): {unmarked}"
