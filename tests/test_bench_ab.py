"""ssr.bench.ab: figure extraction and speedup maths, argument errors, and one real A/B run."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from ssr.bench.ab import FIGURES, ROOT, lookup, summarize, table_rows
from ssr.bench.cli import main as bench_main

WORLD_OLD = {"actions_per_s": {"random": 15.0, "oracle": 8.0}}  # an old REV: no actions_per_cpu_s
WORLD_NEW = {"actions_per_s": {"random": 15.0, "oracle": 10.0}, "actions_per_cpu_s": {"oracle": 11.0}}


def test_lookup_follows_paths_and_reports_missing_keys():
    paths = dict((fig, path) for fig, path, _ in FIGURES["world"])
    assert lookup(WORLD_NEW, paths["oracle_actions_per_s"]) == 10.0
    assert lookup(WORLD_NEW, paths["oracle_actions_per_cpu_s"]) == 11.0
    assert lookup(WORLD_OLD, paths["oracle_actions_per_cpu_s"]) is None
    assert lookup({"actions_per_s": 3.0}, "actions_per_s.oracle") is None  # not a dict on the way
    assert lookup({"decision_s": "fast"}, "decision_s") is None and lookup({"x": True}, "x") is None


def test_every_figure_names_a_direction():
    assert set(FIGURES) == {"world", "spotq", "ssr"}
    assert {better for figs in FIGURES.values() for *_, better in figs} == {"higher", "lower"}


def test_speedup_higher_is_better():
    s = summarize([8.0, 10.0, 9.0], [12.0, 11.0, 13.0], "higher")
    assert s["rev_median"] == 9.0 and s["checkout_median"] == 12.0
    assert s["rev_range"] == [8.0, 10.0] and s["checkout_range"] == [11.0, 13.0]
    assert s["ratio"] == pytest.approx(12 / 9)


def test_speedup_lower_is_better():
    s = summarize([0.30, 0.20], [0.10, 0.10], "lower")  # checkout takes half the time: 2.5x faster
    assert s["rev_median"] == pytest.approx(0.25) and s["ratio"] == pytest.approx(2.5)
    assert summarize([0.1], [0.2], "lower")["ratio"] == pytest.approx(0.5)  # slower checkout: < 1


def test_missing_figures_are_na_not_a_crash():
    s = summarize([None, None], [11.0, 12.0], "higher")
    assert s["rev_median"] is None and s["rev_range"] is None and s["ratio"] is None
    assert summarize([None, 2.0], [4.0, None], "higher")["ratio"] == 2.0  # the values there are
    assert summarize([0.0], [1.0], "higher")["ratio"] is None  # a zero REV figure: no ZeroDivisionError
    rows = table_rows({"world": {"oracle_actions_per_cpu_s": s}})
    assert rows == [["world", "oracle_actions_per_cpu_s", "higher", "n/a", "n/a", "11.5", "11-12", "n/a"]]
    json.dumps(s)  # the summary stays JSON


@pytest.mark.parametrize("argv, message", [
    (["ab"], "usage:"),
    (["ab", "no-such-rev-xyz", "world"], "is not a commit"),
    (["ab", "HEAD", "world", "rounds=0"], "rounds must be an integer >= 1"),
    (["ab", "HEAD", "world", "rounds=two"], "rounds must be an integer >= 1"),
    (["ab", "HEAD", "wrold"], "unknown benchmark(s) ['wrold']"),
    (["ab", "HEAD", "ssr", "trials=3"], "option(s) ['trials'] not taken"),
])
def test_argument_errors_exit_2_with_one_line(argv, message, capsys):
    assert bench_main(argv) == 2
    out, err = capsys.readouterr()
    assert message in err and len(err.strip().splitlines()) == 1 and out == ""


@pytest.mark.slow   # a CLI in a subprocess
def test_bad_rev_from_the_command_line_has_no_traceback():
    p = subprocess.run([sys.executable, "-m", "ssr.bench", "ab", "no-such-rev-xyz"], cwd=ROOT,
                       capture_output=True, text=True)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.strip().splitlines() == [f"error: 'no-such-rev-xyz' is not a commit in {ROOT}"]


def _worktrees() -> set[str]:
    out = subprocess.run(["git", "-C", str(ROOT), "worktree", "list", "--porcelain"], capture_output=True,
                         text=True, check=True).stdout
    return {line.split(" ", 1)[1] for line in out.splitlines() if line.startswith("worktree ")}


@pytest.mark.slow
@pytest.mark.exclusive("git-worktrees")   # both add and remove worktrees of the checkout: never at once
def test_ab_head_against_checkout_end_to_end():
    before = _worktrees()
    p = subprocess.run([sys.executable, "-m", "ssr.bench", "ab", "HEAD", "world", "profile=smoke", "trials=1",
                        "rounds=1"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    s = json.loads(p.stdout.strip().splitlines()[-1])
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    assert s["rev"] == "HEAD" and s["rev_sha"] == head and s["rounds"] == 1 and list(s["benchmarks"]) == ["world"]
    fig = s["benchmarks"]["world"]["figures"]["oracle_actions_per_s"]
    assert len(fig["rev"]) == len(fig["checkout"]) == 1 and fig["rev"][0] > 0 and fig["checkout"][0] > 0
    assert fig["ratio"] == pytest.approx(fig["checkout"][0] / fig["rev"][0])
    # each side imported its own ssr package; the REV worktree is gone afterwards
    assert Path(s["sides"]["checkout"]["ssr"]) == ROOT / "ssr" / "__init__.py"
    rev_tree = s["sides"]["rev"]["tree"]
    assert s["sides"]["rev"]["ssr"] == str(Path(rev_tree) / "ssr" / "__init__.py")
    assert not Path(rev_tree).exists() and rev_tree not in _worktrees() and _worktrees() <= before
    assert "[2/2] world round 1/1" in p.stderr and "speedup" in p.stdout and s["loadavg"]["end"]


@pytest.mark.slow
@pytest.mark.exclusive("git-worktrees")
def test_a_failing_run_exits_1_and_removes_the_worktree():
    before = _worktrees()
    p = subprocess.run([sys.executable, "-m", "ssr.bench", "ab", "HEAD", "world", "trials=many", "rounds=1"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 1 and p.stdout == ""
    assert p.stderr.strip().splitlines()[-1] == "error: world failed on the rev side (exit 2); A/B stopped"
    assert "error: world: trials='many' is not an integer" in p.stderr  # the run's stderr tail
    assert _worktrees() <= before and not any("ssr-ab-" in w for w in _worktrees())
