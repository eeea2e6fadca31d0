"""A/B benchmark: a git revision against this checkout, on the same machine, runs interleaved.

    python -m ssr.bench ab REV [world|spotq|ssr ...] [rounds=3] [KEY=VALUE ...]

    python -m ssr.bench ab HEAD world trials=12              # does my uncommitted change help?
    python -m ssr.bench ab 8b6c49f spotq ssr rounds=5 repeats=3

REV (anything ``git rev-parse`` takes) is checked out into a temporary ``git worktree``, removed at
the end, also on an error or Ctrl-C. The checkout side is the working tree this module lives in, as
it is (uncommitted changes included). Benchmarks default to world, spotq and ssr. For each one,
``rounds`` rounds run both sides, the first side alternating (round 0: REV then checkout, round 1:
checkout then REV, ...); every run is a fresh ``python -m ssr.bench BENCH`` subprocess with its
side's tree as cwd and first on PYTHONPATH (each side's ``ssr`` import is checked once before
timing), and the same environment otherwise, OMP/MKL thread variables included. KEY=VALUE options go
to each benchmark that takes them (``ssr.bench.cli.OPTIONS``: trials, seed: world; repeats: spotq, ssr;
profile: all); an old REV that does not take one fails like any failing run.

Prints a table of the headline figures (``FIGURES``): per side the median and range over rounds,
and the speedup of the checkout over REV (>1: the checkout is faster, whichever way the figure
goes), with the machine and its load average at start and end; "n/a" where a side's JSON lacks a
figure. The last stdout line is one JSON object with all of it. Exit 2 on bad arguments or REV, 1
if a benchmark run fails (its stderr tail is printed). Progress goes to stderr.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ssr.bench.cli import OPTIONS

ROOT = Path(__file__).resolve().parents[2]
BENCHES = ("world", "spotq", "ssr")
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
# benchmark -> (figure, JSON path in its last output line, which way is better)
FIGURES = {
    "world": [("oracle_actions_per_s", "actions_per_s.oracle", "higher"),
              ("oracle_actions_per_cpu_s", "actions_per_cpu_s.oracle", "higher")],
    "spotq": [("train_actions_per_s", "train_actions_per_s", "higher"),
              ("train_actions_per_cpu_s", "train_actions_per_cpu_s", "higher"),
              ("forward_ms", "forward_ms", "lower"),
              ("train_step_ms", "train_step_ms", "lower")],
    "ssr": [("decision_s", "decision_s", "lower"),
            ("speedup_vs_literal", "speedup_vs_literal", "higher")],
}


class Stop(Exception):
    """One line for stderr, and the exit code."""

    def __init__(self, msg: str, code: int):
        super().__init__(msg)
        self.code = code


def lookup(result: dict, path: str) -> float | None:
    """The number at a dotted ``path`` of a benchmark's JSON, or None where it is missing."""
    value = result
    for key in path.split("."):
        if not isinstance(value, dict) or key not in value:
            return None
        value = value[key]
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def summarize(rev: list, checkout: list, better: str) -> dict:
    """Medians and ranges of both sides, and the checkout's speedup over REV (>1: checkout faster)."""
    out: dict = {"better": better, "rev": rev, "checkout": checkout}
    for side, values in (("rev", rev), ("checkout", checkout)):
        vals = [v for v in values if v is not None]
        out[f"{side}_median"] = statistics.median(vals) if vals else None
        out[f"{side}_range"] = [min(vals), max(vals)] if vals else None
    r, c = out["rev_median"], out["checkout_median"]
    num, den = (c, r) if better == "higher" else (r, c)
    out["ratio"] = num / den if num is not None and den else None
    return out


def _num(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.4g}"


def table_rows(results: dict) -> list[list[str]]:
    rows = []
    for bench, figs in results.items():
        for fig, s in figs.items():
            rng = {k: "n/a" if s[f"{k}_range"] is None else "-".join(map(_num, s[f"{k}_range"]))
                   for k in ("rev", "checkout")}
            ratio = "n/a" if s["ratio"] is None else f"{s['ratio']:.3f}x"
            rows.append([bench, fig, s["better"], _num(s["rev_median"]), rng["rev"], _num(s["checkout_median"]),
                         rng["checkout"], ratio])
    return rows


def parse(argv: list[str]) -> tuple[str, list[str], int, dict[str, str]]:
    """(REV, benchmarks, rounds, KEY=VALUE options); Stop(code 2) on bad arguments."""
    if not argv or "=" in argv[0]:
        raise Stop("usage: python -m ssr.bench ab REV [world|spotq|ssr ...] [rounds=3] [KEY=VALUE ...]", 2)
    rev, words = argv[0], argv[1:]
    benches = [w for w in words if "=" not in w]
    kw = dict(w.split("=", 1) for w in words if "=" in w)
    if bad := [b for b in benches if b not in BENCHES]:
        raise Stop(f"error: unknown benchmark(s) {bad}; choose from {list(BENCHES)}", 2)
    benches = list(dict.fromkeys(benches)) or list(BENCHES)
    try:
        rounds = int(kw.pop("rounds", "3"))
    except ValueError:
        rounds = 0
    if rounds < 1:
        raise Stop("error: rounds must be an integer >= 1", 2)
    taken = set().union(*(OPTIONS[b] for b in benches))
    if unknown := sorted(set(kw) - taken):
        raise Stop(f"error: option(s) {unknown} not taken by {benches}; valid: {sorted(taken | {'rounds'})}", 2)
    return rev, benches, rounds, kw


def git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True, text=True).stdout.strip()


def machine() -> dict:
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = "unknown"
    return {"cpu": cpu, "nproc": len(os.sched_getaffinity(0)),
            "threads_env": {v: os.environ.get(v) for v in THREAD_VARS}}


def side_env(tree: Path, side: str) -> dict:
    """The environment of one side's runs: the same for both but PYTHONPATH (and SSR_AB_SIDE, unused by the child)."""
    env = dict(os.environ, SSR_AB_SIDE=side)
    env["PYTHONPATH"] = os.pathsep.join([str(tree)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    return env


def check_import(tree: Path, side: str) -> str:
    """The ``ssr`` package a run on this side imports; Stop(1) unless it is the side's own."""
    code = "import ssr, baselines; print(ssr.__file__); print(baselines.__file__)"
    p = subprocess.run([sys.executable, "-c", code], cwd=tree, env=side_env(tree, side), capture_output=True, text=True)
    files = p.stdout.split()
    if p.returncode or len(files) != 2 or any(Path(f).resolve().parent.parent != tree.resolve() for f in files):
        raise Stop(f"error: {side} side imports {files or p.stderr.strip()[-200:]}, not its own tree {tree}", 1)
    return files[0]


def run_bench(tree: Path, side: str, bench: str, kw: dict[str, str]) -> dict:
    args = [f"{k}={v}" for k, v in kw.items() if k in OPTIONS[bench]]
    p = subprocess.run([sys.executable, "-m", "ssr.bench", bench, *args], cwd=tree, env=side_env(tree, side),
                       stdin=subprocess.DEVNULL, capture_output=True, text=True)
    lines = p.stdout.strip().splitlines()
    try:
        if p.returncode:
            raise ValueError
        return json.loads(lines[-1])
    except (ValueError, IndexError):
        tail = "\n".join((p.stderr.strip().splitlines() or lines)[-20:])
        print(f"--- {bench} on {side} ({' '.join(args)}), exit {p.returncode}; stderr tail:\n{tail}\n---",
              file=sys.stderr)
        why = f"exit {p.returncode}" if p.returncode else "no JSON last line"
        raise Stop(f"error: {bench} failed on the {side} side ({why}); A/B stopped", 1) from None


def ab(rev: str, benches: list[str], rounds: int, kw: dict[str, str]) -> dict:
    """Run the A/B (see the module docstring) and return the JSON summary; prints progress to stderr."""
    try:
        sha = git("rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}")
    except subprocess.CalledProcessError:
        raise Stop(f"error: {rev!r} is not a commit in {ROOT}", 2) from None
    summary: dict = {"rev": rev, "rev_sha": sha, "checkout": git("describe", "--always", "--dirty"),
                     "rounds": rounds, "options": kw, "machine": machine(),
                     "loadavg": {"start": list(os.getloadavg())}, "sides": {}, "benchmarks": {}}
    tmp = Path(tempfile.mkdtemp(prefix="ssr-ab-"))
    worktree = tmp / sha[:12]
    try:
        git("worktree", "add", "--detach", str(worktree), sha)
        trees = {"rev": worktree, "checkout": ROOT}
        for side, tree in trees.items():
            summary["sides"][side] = {"tree": str(tree), "ssr": check_import(tree, side)}
        n, total = 0, len(benches) * rounds * 2
        for bench in benches:
            values: dict = {"rev": [], "checkout": []}
            load0 = list(os.getloadavg())
            for r in range(rounds):
                for side in ("rev", "checkout") if r % 2 == 0 else ("checkout", "rev"):
                    n += 1
                    print(f"[{n}/{total}] {bench} round {r + 1}/{rounds}: {side}", file=sys.stderr, flush=True)
                    t = time.perf_counter()
                    result = run_bench(trees[side], side, bench, kw)
                    values[side].append({fig: lookup(result, path) for fig, path, _ in FIGURES[bench]})
                    print(f"      {time.perf_counter() - t:.1f} s", file=sys.stderr, flush=True)
            figures = {fig: {"path": path, **summarize([v[fig] for v in values["rev"]],
                                                       [v[fig] for v in values["checkout"]], better)}
                       for fig, path, better in FIGURES[bench]}
            summary["benchmarks"][bench] = {"figures": figures,
                                            "loadavg": {"start": load0, "end": list(os.getloadavg())}}
    except subprocess.CalledProcessError as e:
        raise Stop(f"error: {' '.join(e.cmd[3:5])} failed: {(e.stderr or '').strip()[-300:]}", 1) from None
    finally:
        gone = subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(worktree)],
                              capture_output=True).returncode == 0
        shutil.rmtree(tmp, ignore_errors=True)
        if not gone:  # e.g. interrupted inside worktree add: drop its record, now that the folder is gone
            subprocess.run(["git", "-C", str(ROOT), "worktree", "prune"], capture_output=True)
    summary["loadavg"]["end"] = list(os.getloadavg())
    return summary


def report(s: dict) -> str:
    from tabulate import tabulate

    m, la = s["machine"], s["loadavg"]
    head = (f"A/B: REV {s['rev_sha'][:8]} ({s['rev']}) vs checkout {s['checkout']}; rounds={s['rounds']}; "
            f"options: {' '.join(f'{k}={v}' for k, v in s['options'].items()) or 'none'}\n"
            f"machine: {m['cpu']}, nproc {m['nproc']}; load average {' '.join(f'{x:.2f}' for x in la['start'])} "
            f"at start, {' '.join(f'{x:.2f}' for x in la['end'])} at end")
    figs = {bench: b["figures"] for bench, b in s["benchmarks"].items()}
    headers = ["bench", "figure", "better", f"REV {s['rev_sha'][:8]} median", "range", "checkout median", "range",
               "speedup (checkout/REV)"]
    return head + "\n" + tabulate(table_rows(figs), headers=headers, disable_numparse=True)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    old = signal.getsignal(signal.SIGTERM)
    try:
        signal.signal(signal.SIGTERM, signal.default_int_handler)  # as Ctrl-C: the worktree is removed
    except ValueError:  # not the main thread
        old = None
    try:
        summary = ab(*parse(argv))
    except Stop as e:
        print(e, file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        print("error: interrupted (the worktree is removed)", file=sys.stderr)
        return 130
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)
    print(report(summary))
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
