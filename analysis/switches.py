"""Paired effect of each protocol switch / SSR ablation on one method (issue 9).

    python analysis/switches.py BASE_RUNS SWITCH_RUNS [SWITCH_RUNS ...] [--method ssr_ccd]
                                [--null NULL_RUNS]

BASE_RUNS is a sweep folder with the default protocol; each SWITCH_RUNS folder holds the same
method run with one switch flipped (its name labels the row). Trials are paired on (profile, fold, env,
policy_seed, trial), i.e. on identical scenes, and only pairs present in both count. Prints one
markdown table: per task, successes default -> switched, and the exact McNemar p-value pooled
over tasks with the discordant pairs (+ switched only / - default only).

NULL_RUNS (optional) is the noise floor: the same sweep as BASE_RUNS run again, nothing
switched. Its discordant pairs against BASE_RUNS are what re-running alone moves (physics and
thread timing), so each row also shows its discordant count beside the null run's, and a last
line gives the null run's own count.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

from analysis import metrics
from analysis.loading import load_trials
from ssr.core.config import TASKS

PAIR_KEY = ["profile", "fold", "env", "policy_seed", "trial"]


def paired_effect(base: pd.DataFrame, switched: pd.DataFrame, method: str,
                  key: list[str] = PAIR_KEY) -> dict:
    """{task: (n, base successes, switched successes)} and the pooled McNemar (b01, b10, p).

    b01: pairs where only the switched run succeeded; b10: only the base run. ``key``: the
    columns that pair two trials (the grid study leaves out ``profile``); "pairs" holds the
    merged frame's length and "merged" the frame itself (columns ``<col>_a`` / ``<col>_b``).
    """
    a = base[base["method"] == method]
    b = switched[switched["method"] == method]
    m = a.merge(b, on=key, suffixes=("_a", "_b"))
    per = {t: (int((m["fold"] == t).sum()), int(m.loc[m["fold"] == t, "success_a"].sum()),
               int(m.loc[m["fold"] == t, "success_b"].sum())) for t in TASKS if (m["fold"] == t).any()}
    return {"tasks": per, "mcnemar": metrics.mcnemar_exact(m["success_a"].to_numpy(bool),
                                                           m["success_b"].to_numpy(bool)), "pairs": len(m),
            "merged": m}


def discordant(effect: dict) -> int:
    """How many pairs of :func:`paired_effect` disagree (either way)."""
    b01, b10, _ = effect["mcnemar"]
    return b01 + b10


def null_line(effect: dict, name: str) -> str:
    """One sentence on the null run's own discordant pairs (the noise floor)."""
    b01, b10, p = effect["mcnemar"]
    return (f"null run {name}: {b01 + b10} discordant pairs of {effect['pairs']} (+{b01} / -{b10}, "
            f"p = {p:.3g}) with nothing switched: the noise floor of every row above")


def _trials(path: str, method: str) -> pd.DataFrame | None:
    """The sweep folder's trials, or None (after one error line) when it holds none of ``method``."""
    trials = load_trials([path])
    if trials.empty or "method" not in trials.columns or not (trials["method"] == method).any():
        print(f"error: {path} holds no {method} trials; give a sweep folder (its index.jsonl) that ran "
              f"method={method}, or another --method", file=sys.stderr)
        return None
    return trials


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("base")
    ap.add_argument("switched", nargs="+")
    ap.add_argument("--method", default="ssr_ccd")
    ap.add_argument("--null", metavar="NULL_RUNS", help="the base sweep run again (nothing "
                    "switched): its discordant pairs are shown beside each switch's")
    args = ap.parse_args(argv)
    folders = [args.base, *args.switched] + ([args.null] if args.null is not None else [])
    loaded = {d: _trials(d, args.method) for d in dict.fromkeys(folders)}   # each folder read once
    if any(t is None for t in loaded.values()):
        return 2
    base = loaded[args.base]
    null = None
    if args.null is not None:
        null = paired_effect(base, loaded[args.null], args.method)
        if null["pairs"] == 0:
            print(f"error: --null {args.null} has no {args.method} trial on a scene of {args.base}; "
                  "pass a rerun of the base sweep", file=sys.stderr)
            return 2
    extra = " | discordant (switch / null) |" if null else " |"
    print("| switch | " + " | ".join(TASKS) + " | pairs | McNemar p (pooled)" + extra)
    print("|---|" + "---|" * (len(TASKS) + 2 + (null is not None)))
    for d in args.switched:
        eff = paired_effect(base, loaded[d], args.method)
        cells = [f"{eff['tasks'][t][1]} -> {eff['tasks'][t][2]} of {eff['tasks'][t][0]}" if t in eff["tasks"]
                 else "-" for t in TASKS]
        b01, b10, p = eff["mcnemar"]
        tail = f" | {discordant(eff)} / {discordant(null)} |" if null else " |"
        print(f"| {Path(d).name} | " + " | ".join(cells) + f" | {eff['pairs']} | {p:.3g} (+{b01} / -{b10})"
              + tail)
    if null is not None:
        print()
        print(null_line(null, Path(args.null).name))
    return 0


if __name__ == "__main__":
    sys.exit(main())
