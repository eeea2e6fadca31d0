"""Per-cell summaries of validated per-trial rows: Table 2 cells and averages over tasks.

A cell is one (profile, method, task, env); an average is one (profile, method, env) over its
tasks. Either may hold several policy seeds (training runs). Values (``analysis.metrics``):

- Each registered metric (``metrics.METRICS``: success_rate, action_efficiency, progress,
  recovery) is the mean over tasks of the mean over seeds of each seed's value; with one seed
  that is today's per-trial value. Its columns and its interval come from its definition
  (``metrics.Metric``), so nothing here names one. The four:
- One seed everywhere: success gets the Wilson interval (at n = all trials for an average),
  progress +- SE (sqrt(sum SE_t^2) / T for an average), action efficiency a one-level BCa
  bootstrap over trials (stratified by task for an average). Recovery is a proportion of the
  reversed trials in a cell, so it gets their Wilson interval there (a bootstrap collapses to
  [0, 0] at 0 of 7); an average's recovery (a mean of per-task ratios) gets the bootstrap.
- Several seeds: every rate metric gets the crossed seed x scene bootstrap (trial i is the same
  scene for every seed, so each seed's trials are aligned by trial index; an average draws each
  replicate's seeds once for all its tasks, since seed k is one training campaign:
  ``metrics.seed_bootstrap``), and progress_se is that bootstrap's standard error.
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

import pandas as pd

from analysis import metrics
from analysis.loading import validate_trials

CELL_KEY = ("profile", "method", "task", "env")
COUNT_COLUMNS = ("trials", "successes", "seeds")
COST_COLUMNS = ("train_steps", "annotated_actions", "tie_rate")
SEED_COLUMNS = ("seed_values", "seed_sd")


def summary_columns() -> tuple[str, ...]:
    """The columns of :func:`summarize_trials`: the cell key, the counts, each registered
    metric's columns (``metrics.Metric.columns``), the costs and the per-seed values."""
    return (CELL_KEY + COUNT_COLUMNS + tuple(c for m in metrics.METRICS.values() for c in m.columns)
            + COST_COLUMNS + SEED_COLUMNS)


def _nan_none(v: float) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def summarize_group(by_task: dict[str, pd.DataFrame]) -> dict:
    """Summary of validated rows split by task (one task: a Table 2 cell; several: an average).

    Returns the :func:`summary_columns` values other than the cell key, plus ``tasks``.
    """
    if not by_task or any(g.empty for g in by_task.values()):
        raise ValueError("summarize_group needs at least one task with trial rows")
    cell = {t: {int(s): gs for s, gs in g.groupby("policy_seed", sort=True)}
            for t, g in by_task.items()}
    registry = tuple(metrics.METRICS.values())
    allrows = pd.concat(by_task.values())
    out: dict = dict(tasks=len(by_task), trials=len(allrows),
                     successes=int(allrows["success"].sum()),
                     seeds=len({s for seeds in cell.values() for s in seeds}))
    out |= {c: count(allrows) for m in registry for c, count in m.counts}
    out |= dict(train_steps=float(allrows["train_steps"].mean()),
                annotated_actions=float(allrows["annotated_actions"].mean()),
                tie_rate=tie_rate(allrows))
    for m in registry:
        value, low, high, se = m.interval(m, cell)
        out[m.name] = value
        out |= dict(zip(m.ci_columns, (low, high)))
        if m.se:
            out[m.se] = se
    per_seed = {m.name: m.seed_values(cell) for m in registry}
    seeds = sorted({s for seeds in cell.values() for s in seeds})
    out["seed_values"] = {str(s): {name: v[s] for name, v in per_seed.items()} for s in seeds}
    out["seed_sd"] = {name: _nan_none(metrics.seed_sd(list(v.values())))
                      for name, v in per_seed.items()}
    return out


def tie_rate(rows: pd.DataFrame) -> float:
    """Share of pair decisions with a tie at the minimum over ``rows`` (NaN when none recorded)."""
    if "tied_decisions" not in rows.columns or "pair_decisions" not in rows.columns:
        return math.nan
    tied = pd.to_numeric(rows["tied_decisions"], errors="coerce").fillna(0).sum()
    total = pd.to_numeric(rows["pair_decisions"], errors="coerce").fillna(0).sum()
    return float(tied / total) if total > 0 else math.nan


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
    return pd.DataFrame(rows, columns=list(summary_columns()))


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
