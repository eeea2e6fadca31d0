"""Does each of the paper's method orderings (``analysis.paper.ORDERINGS``) hold, per policy seed?

One row per (profile, ordering, task) of the sim env where both methods have trials: each
seed's successes of the two methods on the same scenes, whether the ordering holds for that seed,
for every seed, and for the mean over seeds, next to the paper's two success rates. A seed only
one of the methods ran is left out (the row's ``seeds`` lists the seeds compared).
"""
from __future__ import annotations

import operator

import numpy as np
import pandas as pd

from analysis import paper
from analysis.loading import validate_trials

_OPS = {">": operator.gt, ">=": operator.ge}
SIM_ENV = "sim"  # the env the orderings are checked on (the paper's Table 2 is sim only)
ORDERING_COLUMNS = ("profile", "ordering", "task", "method_a", "relation", "method_b", "seeds",
                    "successes_a", "successes_b", "trials", "holds", "holds_every_seed",
                    "holds_on_mean", "paper_a", "paper_b")


def build_orderings(trials: pd.DataFrame, sim_env: str = SIM_ENV) -> pd.DataFrame:
    """The ORDERING_COLUMNS frame (lists are per seed, in ``seeds`` order)."""
    df = validate_trials(trials)
    df = df[df["env"] == sim_env]
    rows = []
    for profile, pg in df.groupby("profile", sort=False):
        counts = pg.groupby(["method", "task", "policy_seed"])["success"].agg(["sum", "size"])
        ran = set(counts.index.droplevel(2))
        for a, rel, b, tasks in paper.ORDERINGS:
            for task in tasks:
                if (a, task) not in ran or (b, task) not in ran:
                    continue
                ca, cb = counts.loc[(a, task)], counts.loc[(b, task)]
                seeds = sorted(set(ca.index) & set(cb.index))
                if not seeds:
                    continue
                ca, cb = ca.loc[seeds], cb.loc[seeds]
                ka, kb = ca["sum"].astype(int).tolist(), cb["sum"].astype(int).tolist()
                n = [int(x) for x in np.minimum(ca["size"], cb["size"])]
                rate_a, rate_b = (ca["sum"] / ca["size"]).tolist(), (cb["sum"] / cb["size"]).tolist()
                holds = [bool(_OPS[rel](x, y)) for x, y in zip(rate_a, rate_b)]
                mean_a, mean_b = sum(rate_a) / len(seeds), sum(rate_b) / len(seeds)
                rows.append(dict(
                    profile=profile, ordering=f"{a} {rel} {b}", task=task, method_a=a,
                    relation=rel, method_b=b, seeds=[int(s) for s in seeds], successes_a=ka,
                    successes_b=kb, trials=n, holds=holds, holds_every_seed=all(holds),
                    holds_on_mean=bool(_OPS[rel](mean_a, mean_b)),
                    paper_a=paper.table2_values(a, task).get("success_rate"),
                    paper_b=paper.table2_values(b, task).get("success_rate")))
    return pd.DataFrame(rows, columns=list(ORDERING_COLUMNS))


def display_orderings(df: pd.DataFrame) -> pd.DataFrame:
    """Formatted rows: per seed "a vs b of n", and whether the ordering holds for it."""
    out = []
    for r in df.to_dict("records"):
        per_seed = "; ".join(f"s{s}: {x} vs {y} of {n} ({'holds' if h else 'FAILS'})" for s, x, y, n, h in
                             zip(r["seeds"], r["successes_a"], r["successes_b"], r["trials"],
                                 r["holds"]))
        pa, pb = r["paper_a"], r["paper_b"]
        out.append({"Ordering": r["ordering"], "Task": r["task"], "Profile": r["profile"],
                    "Per seed (successes)": per_seed,
                    "Every seed": "yes" if r["holds_every_seed"] else "no",
                    "Seed mean": "yes" if r["holds_on_mean"] else "no",
                    "Paper": "–" if pa is None or pb is None else f"{pa:.0%} vs {pb:.0%}"})
    return pd.DataFrame(out)
