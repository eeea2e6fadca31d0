"""Per-cell summaries of validated per-trial rows: Table 2 cells and averages over tasks.

A cell is one (profile, method, task, env); an average is one (profile, method, env) over its
tasks. Either may hold several policy seeds (training runs). Values (``analysis.metrics``):

- Each rate metric (success_rate, action_efficiency, progress, recovery) is the mean over tasks
  of the mean over seeds of each seed's value; with one seed that is today's per-trial value.
- One seed everywhere: success gets the Wilson interval (at n = all trials for an average),
  progress +- SE (sqrt(sum SE_t^2) / T for an average), action efficiency a one-level BCa
  bootstrap over trials (stratified by task for an average). Recovery is a proportion of the
  reversed trials in a cell, so it gets their Wilson interval there (a bootstrap collapses to
  [0, 0] at 0 of 7); an average's recovery (a mean of per-task ratios) gets the bootstrap.
- Several seeds: every rate metric gets the crossed seed x scene bootstrap (trial i is the same
  scene for every seed, so each seed's trials are aligned by trial index), and progress_se is
  that bootstrap's standard error.
- ``seed_values``: {seed: {metric: value}} (an average's per-seed value averages the tasks that
  seed ran); ``seed_sd``: {metric: SD over seeds} (None with one seed). ``seeds``: how many.
- Recovery averages the tasks (and seeds) that have one; it is NaN when none has.
- Costs (train_steps, annotated_actions) are means over trials.
- ``tie_rate``: the share of SSR decisions with more than one policy-demo pair at the minimum
  score (sum of ``tied_decisions`` / sum of ``pair_decisions`` over the trials); NaN for
  methods without pair decisions and for rows that predate these columns.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np
import pandas as pd

from analysis import metrics
from analysis.io import validate_trials

CELL_KEY = ("profile", "method", "task", "env")
CI_METRICS = ("success_rate", "action_efficiency", "recovery")
SUMMARY_COLUMNS = (
    "profile", "method", "task", "env", "trials", "successes", "seeds", "success_rate",
    "success_ci_low", "success_ci_high", "action_efficiency", "action_efficiency_ci_low",
    "action_efficiency_ci_high", "progress", "progress_se", "reversal_trials", "recovered",
    "recovery", "recovery_ci_low", "recovery_ci_high", "train_steps", "annotated_actions",
    "tie_rate", "seed_values", "seed_sd")


def _ci_names(metric: str) -> tuple[str, str]:
    stem = "success" if metric == "success_rate" else metric
    return f"{stem}_ci_low", f"{stem}_ci_high"


def _terms(g: pd.DataFrame, task: str) -> dict[str, Optional[metrics.Terms]]:
    """{metric: per-trial (num, den) of one seed's rows (``metrics.metric_cells``), or None}."""
    cols = (g["success"].to_numpy(bool), g["n_actions"].to_numpy(), g["ideal_actions"].to_numpy(),
            g["max_progress"].to_numpy(), g["had_reversal"].to_numpy(bool))
    return {m: metrics.metric_cells(m, task, *cols) for m in metrics.RATE_METRICS}


def _strata(per: dict, trial_ids: dict, metric: str) -> list[list[metrics.Terms]]:
    """strata[t][s]: the seeds of each task that have ``metric``, aligned by trial (scene)."""
    strata = []
    for t, seeds in per.items():
        have = [(trial_ids[t][s], terms[metric]) for s, terms in seeds.items()
                if terms[metric] is not None]
        if have:
            strata.append(metrics.align_by_scene(have))
    return strata


def _nan_none(v: float) -> Optional[float]:
    return None if v is None or not math.isfinite(v) else float(v)


def summarize_group(by_task: dict[str, pd.DataFrame]) -> dict:
    """Summary of validated rows split by task (one task: a Table 2 cell; several: an average).

    Returns the SUMMARY_COLUMNS values other than the cell key, plus ``tasks``.
    """
    if not by_task or any(g.empty for g in by_task.values()):
        raise ValueError("summarize_group needs at least one task with trial rows")
    by_seed = {t: {int(s): gs for s, gs in g.groupby("policy_seed", sort=True)}
               for t, g in by_task.items()}
    per = {t: {s: _terms(gs, t) for s, gs in seeds.items()} for t, seeds in by_seed.items()}
    trial_ids = {t: {s: gs["trial"].to_numpy(int) for s, gs in seeds.items()}
                 for t, seeds in by_seed.items()}
    multi = any(len(seeds) > 1 for seeds in per.values())
    allrows = pd.concat(by_task.values())
    n, k = len(allrows), int(allrows["success"].sum())
    out: dict = dict(tasks=len(by_task), trials=n, successes=k,
                     seeds=len({s for seeds in per.values() for s in seeds}),
                     reversal_trials=int(allrows["had_reversal"].sum()),
                     recovered=int((allrows["success"] & allrows["had_reversal"]).sum()),
                     train_steps=float(allrows["train_steps"].mean()),
                     annotated_actions=float(allrows["annotated_actions"].mean()),
                     tie_rate=tie_rate(allrows))
    for m in metrics.RATE_METRICS:
        strata = _strata(per, trial_ids, m)
        lo_name, hi_name = _ci_names(m)
        if not strata:
            out[m] = math.nan
            out[lo_name] = out[hi_name] = math.nan
            continue
        one_cell = not multi and len(by_task) == 1
        if not multi and (m in ("success_rate", "progress") or (m == "recovery" and one_cell)):
            out[m] = metrics.seed_estimate(strata)  # closed forms below
            lo = hi = se = math.nan
        else:
            out[m], lo, hi, se = metrics.seed_bootstrap(strata)
        if m == "progress":
            out["progress_se"] = se if multi else _progress_se(by_task)
        elif m == "success_rate" and not multi:
            lo, hi = metrics.wilson_interval(k, n) if one_cell \
                else metrics.wilson_interval(out[m] * n, n)
        elif m == "recovery" and one_cell:
            lo, hi = metrics.wilson_interval(out["recovered"], out["reversal_trials"])
        if m != "progress":
            out[lo_name], out[hi_name] = lo, hi
    seeds = sorted({s for seeds in per.values() for s in seeds})
    values = {}
    for s in seeds:
        row = {}
        for m in metrics.RATE_METRICS:
            v = [metrics.ratio(*per[t][s][m]) for t in per if s in per[t] and per[t][s][m]
                 is not None]
            row[m] = float(np.mean(v)) if v else None
        values[str(s)] = row
    out["seed_values"] = values
    out["seed_sd"] = {m: _nan_none(metrics.seed_sd([values[str(s)][m] for s in seeds]))
                      for m in metrics.RATE_METRICS}
    return out


def tie_rate(rows: pd.DataFrame) -> float:
    """Share of pair decisions with a tie at the minimum over ``rows`` (NaN when none recorded)."""
    if "tied_decisions" not in rows.columns or "pair_decisions" not in rows.columns:
        return math.nan
    tied = pd.to_numeric(rows["tied_decisions"], errors="coerce").fillna(0).sum()
    total = pd.to_numeric(rows["pair_decisions"], errors="coerce").fillna(0).sum()
    return float(tied / total) if total > 0 else math.nan


def _progress_se(by_task: dict[str, pd.DataFrame]) -> float:
    """One seed: the per-trial SE of a cell, or sqrt(sum SE_t^2) / T over tasks."""
    se = np.array([metrics.progress_mean_se(g["max_progress"].to_numpy())[1]
                   for g in by_task.values()])
    return float(se[0]) if se.size == 1 else float(math.sqrt((se ** 2).sum()) / se.size)


def summarize_trials(df: pd.DataFrame) -> pd.DataFrame:
    """Table 2 values per (profile, method, task, env) from per-trial rows (validated first).

    A recovery of None (unstack, or no reversal) is NaN in the returned frame.
    """
    df = validate_trials(df)
    rows = []
    for key, g in df.groupby(list(CELL_KEY), sort=False):
        cell = dict(zip(CELL_KEY, key))
        s = summarize_group({cell["task"]: g})
        s.pop("tasks")
        rows.append(cell | s)
    return pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS))


def average_over_tasks(rows: pd.DataFrame) -> dict:
    """One (profile, method, env)'s validated rows averaged over their tasks (Table 4 style)."""
    if rows.empty:
        raise ValueError("average_over_tasks needs at least one trial row")
    return summarize_group({t: g for t, g in rows.groupby("task", sort=False)})


def efficiency_columns(success: float, progress: float, train_steps: float,
                       annotated_actions: float) -> dict[str, float]:
    """Table 4's compute and sample efficiency columns."""
    return dict(success_per_train_step=metrics.compute_efficiency(success, train_steps),
                progress_per_train_step=metrics.compute_efficiency(progress, train_steps),
                success_per_annotated_action=metrics.sample_efficiency(success, annotated_actions),
                progress_per_annotated_action=metrics.sample_efficiency(progress,
                                                                        annotated_actions))


def run_scores(df: pd.DataFrame) -> pd.DataFrame:
    """Success rate per run, a run being one (profile, method, env, task, policy_seed).

    Columns: profile, method, env, task, policy_seed, trials, score (the input of
    :func:`analysis.metrics.performance_profile`).
    """
    df = validate_trials(df)
    keys = ["profile", "method", "env", "task", "policy_seed"]
    out = df.groupby(keys, sort=False)["success"].agg(trials="size", score="mean")
    return out.reset_index()
