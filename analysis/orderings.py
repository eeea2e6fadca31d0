"""Does each of the paper's method orderings (``analysis.paper.ORDERINGS``) hold, per policy seed?

One row per (profile, ordering, task) of the sim env where both methods have trials: each
seed's successes of the two methods on the same scenes, whether the ordering holds for that seed,
for every seed, and for the mean over seeds, next to the paper's two success rates. A seed only
one of the methods ran is left out (the row's ``seeds`` lists the seeds compared).

With several scene sets (``analysis.loading.SCENE_SETS``) the orderings are built on each set and
pooled (a ``scenes`` column), and :func:`across_scene_sets` says on which sets each one holds: a
finding that holds on one set only is reported as such.
"""
from __future__ import annotations

import operator
from typing import Sequence

import numpy as np
import pandas as pd

from analysis import paper
from analysis.loading import POOLED_SCENES, SCENE_COL, validate_trials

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


ACROSS_COLUMNS = ("profile", "ordering", "task", "method_a", "relation", "method_b", "sets",
                  "holds_on_mean", "holds_every_seed", "on_mean", "on_every_seed")


def across_scene_sets(stacked: pd.DataFrame, sets: Sequence[str]) -> pd.DataFrame:
    """Per (profile, ordering, task): on which scene sets the ordering holds.

    stacked: ORDERING_COLUMNS rows of each set in ``sets`` and of POOLED_SCENES, with a SCENE_COL
    column. ``holds_on_mean`` / ``holds_every_seed``: {set: bool, None where the set has no row
    (a method not run on it)} for every set and pooled; ``on_mean`` / ``on_every_seed``: the
    verdict over the sets (:func:`scene_verdict`; pooled is shown but is not an independent set).
    """
    rows: list[dict] = []
    if stacked.empty:
        return pd.DataFrame(rows, columns=list(ACROSS_COLUMNS))
    for (profile, ordering, task), g in stacked.groupby(["profile", "ordering", "task"], sort=False):
        by = g.set_index(SCENE_COL)
        first = g.iloc[0]
        holds = {c: {s: bool(by.at[s, c]) if s in by.index else None for s in (*sets, POOLED_SCENES)}
                 for c in ("holds_on_mean", "holds_every_seed")}
        rows.append(dict(profile=profile, ordering=ordering, task=task, method_a=first["method_a"],
                         relation=first["relation"], method_b=first["method_b"], sets=list(sets),
                         **holds, on_mean=scene_verdict(holds["holds_on_mean"], sets),
                         on_every_seed=scene_verdict(holds["holds_every_seed"], sets)))
    return pd.DataFrame(rows, columns=list(ACROSS_COLUMNS))


def _both(names: Sequence[str]) -> str:
    return " and ".join(names)


def scene_verdict(holds: dict[str, bool | None], sets: Sequence[str]) -> str:
    """"holds on both sets", "only on test", "holds on neither set" (or "on all 3 sets", "on no
    set"); a set without a row (None) is named as not compared."""
    compared = [s for s in sets if holds.get(s) is not None]
    yes = [s for s in compared if holds[s]]
    absent = [s for s in sets if s not in compared]
    if absent:
        parts = [f"holds on {_both(yes)}"] if yes else []
        parts += [f"fails on {_both([s for s in compared if s not in yes])}"] if len(yes) < len(compared) else []
        return "; ".join(parts + [f"not compared on {_both(absent)}"])
    if len(yes) == len(sets):
        return "holds on both sets" if len(sets) == 2 else f"holds on all {len(sets)} sets"
    if not yes:
        return "holds on neither set" if len(sets) == 2 else "holds on no set"
    return f"only on {_both(yes)}"


def _holds_cell(mean: bool | None, every: bool | None) -> str:
    if mean is None:
        return "–"
    return ("holds (every seed)" if every else "holds (seed mean)") if mean else "fails"


def display_across_sets(df: pd.DataFrame) -> pd.DataFrame:
    """Formatted rows: per set whether the ordering holds, then the verdicts over the sets."""
    out = []
    for r in df.to_dict("records"):
        cells = {s: _holds_cell(r["holds_on_mean"][s], r["holds_every_seed"][s])
                 for s in r["holds_on_mean"]}
        out.append({"Ordering": r["ordering"], "Task": r["task"], "Profile": r["profile"], **cells,
                    "Seed mean": r["on_mean"], "Every seed": r["on_every_seed"]})
    return pd.DataFrame(out)
