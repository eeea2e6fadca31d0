"""Paired effect of each protocol switch / SSR ablation on one method (issue 9).

    python analysis/switches.py BASE_RUNS SWITCH_RUNS [SWITCH_RUNS ...] [--method ssr_ccd]

BASE_RUNS is a sweep folder with the default protocol; each SWITCH_RUNS folder holds the same
method run with one switch flipped (its name labels the row). Trials are paired on (profile, fold, env,
policy_seed, trial), i.e. on identical scenes, and only pairs present in both count. Prints one
markdown table: per task, successes default -> switched, and the exact McNemar p-value pooled
over tasks.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from analysis import metrics
from analysis.loading import load_trials
from ssr.core.config import TASKS

PAIR_KEY = ["profile", "fold", "env", "policy_seed", "trial"]


def paired_effect(base, switched, method: str) -> dict:
    """{task: (n, base successes, switched successes)} and the pooled McNemar (b01, b10, p)."""
    a = base[base["method"] == method]
    b = switched[switched["method"] == method]
    m = a.merge(b, on=PAIR_KEY, suffixes=("_a", "_b"))
    per = {t: (int((m["fold"] == t).sum()), int(m.loc[m["fold"] == t, "success_a"].sum()),
               int(m.loc[m["fold"] == t, "success_b"].sum())) for t in TASKS if (m["fold"] == t).any()}
    return {"tasks": per, "mcnemar": metrics.mcnemar_exact(m["success_a"].to_numpy(bool),
                                                           m["success_b"].to_numpy(bool)), "pairs": len(m)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("base")
    ap.add_argument("switched", nargs="+")
    ap.add_argument("--method", default="ssr_ccd")
    args = ap.parse_args(argv)
    base = load_trials([args.base])
    print("| switch | " + " | ".join(TASKS) + " | pairs | McNemar p (pooled) |")
    print("|---|" + "---|" * (len(TASKS) + 2))
    for d in args.switched:
        eff = paired_effect(base, load_trials([d]), args.method)
        cells = [f"{eff['tasks'][t][1]} -> {eff['tasks'][t][2]} of {eff['tasks'][t][0]}" if t in eff["tasks"]
                 else "-" for t in TASKS]
        b01, b10, p = eff["mcnemar"]
        print(f"| {Path(d).name} | " + " | ".join(cells) + f" | {eff['pairs']} | {p:.3g} (+{b01} / -{b10}) |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
