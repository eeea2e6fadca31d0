"""The one implementation of every evaluation metric (paper Sec. C.2, DESIGN.md "Contracts").

Used by the tables (``analysis/tables.py``), the sweep summaries and the tests. All rates are
fractions in [0, 1]. Conventions chosen here:

- progress SE with one trial is NaN (the sample standard deviation is undefined), not 0.
- recovery is None for unstack (no notion of recovery) and when no trial reversed.
- sample efficiency with 0 annotated actions is NaN (undefined), not inf.
- Task averages (Table 4, Table 5's average row): plain means of the per-task values; the
  progress SE of the average is sqrt(sum SE_t^2) / T (independent tasks); recovery averages the
  tasks that have one; the success interval is Wilson on the averaged rate with n = all trials
  (the pooled Wilson interval whenever every task has the same number of trials).
"""
from __future__ import annotations

import math
from typing import Optional, Sequence, Union

import numpy as np
import pandas as pd
from scipy.stats import binomtest

NO_RECOVERY_TASKS = frozenset({"unstack"})
MAX_PROGRESS = 4
SeqLike = Union[Sequence[int], np.ndarray, str]


def _bool_array(x: Sequence[bool], name: str) -> np.ndarray:
    a = np.asarray(x)
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D; got shape {a.shape}")
    if a.dtype != bool:
        if not np.isin(a, (0, 1)).all():
            raise ValueError(f"{name} must be booleans (or 0/1); got {a[:5].tolist()}...")
        a = a.astype(bool)
    return a


def success_rate(success: Sequence[bool]) -> float:
    """Fraction of successful trials; raises on an empty input."""
    s = _bool_array(success, "success")
    if s.size == 0:
        raise ValueError("success_rate of zero trials is undefined")
    return float(s.mean())


def wilson_interval(k: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for k successes in n trials (k may be fractional for averages)."""
    if n <= 0:
        raise ValueError(f"wilson_interval needs n > 0 trials; got n={n}")
    if not 0 <= k <= n:
        raise ValueError(f"wilson_interval needs 0 <= k <= n; got k={k}, n={n}")
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def action_efficiency(n_actions: Sequence[int], ideal: Union[int, Sequence[int]]) -> float:
    """ideal x trials / sum over trials of max(n_actions, ideal); ideal may be per trial."""
    n = np.asarray(n_actions, dtype=float)
    if n.ndim != 1 or n.size == 0:
        raise ValueError(f"action_efficiency needs a non-empty 1-D n_actions; got shape {n.shape}")
    i = np.broadcast_to(np.asarray(ideal, dtype=float), n.shape)
    if (n < 0).any() or (i < 1).any():
        raise ValueError("action_efficiency needs n_actions >= 0 and ideal >= 1")
    return float(i.sum() / np.maximum(n, i).sum())


def progress_mean_se(max_progress: Sequence[int]) -> tuple[float, float]:
    """(mean, SE) of max_progress / 4; SE = std(ddof=1) / sqrt(n), NaN for a single trial."""
    p = np.asarray(max_progress, dtype=float)
    if p.ndim != 1 or p.size == 0:
        raise ValueError(f"progress needs a non-empty 1-D max_progress; got shape {p.shape}")
    if ((p < 0) | (p > MAX_PROGRESS)).any():
        raise ValueError(f"max_progress must lie in 0..{MAX_PROGRESS}; got {p.min()}..{p.max()}")
    f = p / MAX_PROGRESS
    se = float(f.std(ddof=1) / math.sqrt(f.size)) if f.size > 1 else math.nan
    return float(f.mean()), se


def parse_progress_seq(value: object) -> tuple[int, ...]:
    """A progress sequence as a tuple of ints, from a list/array or a space-separated string.

    Also accepts "[1, 2, 3]" (a list written to CSV). None/NaN/"" mean an empty sequence.
    """
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ()
    if isinstance(value, str):
        tokens = value.strip().strip("[]()").replace(",", " ").split()
    else:
        tokens = list(np.asarray(value).ravel())
    out = []
    for t in tokens:
        try:
            f = float(t)
        except (TypeError, ValueError):
            raise ValueError(f"progress_seq entry {t!r} is not a number (in {value!r})") from None
        if not f.is_integer():
            raise ValueError(f"progress_seq entry {t!r} is not an integer (in {value!r})")
        out.append(int(f))
    return tuple(out)


def detect_reversal(progress_seq: SeqLike, initial: Optional[int] = None) -> bool:
    """True when progress drops from one action to the next (any drop is a reversal).

    progress_seq holds the progress after each action; ``initial`` (the progress before the
    first action) is prepended when given, so a first action that undoes progress counts.
    """
    seq = parse_progress_seq(progress_seq) if isinstance(progress_seq, str) else tuple(progress_seq)
    if initial is not None:
        seq = (initial,) + seq
    return any(b < a for a, b in zip(seq, seq[1:]))


def recovery(success: Sequence[bool], had_reversal: Sequence[bool], task: str) -> Optional[float]:
    """Successes among trials with a reversal / trials with a reversal.

    None for unstack (no notion of recovery) and when no trial reversed.
    """
    s, r = _bool_array(success, "success"), _bool_array(had_reversal, "had_reversal")
    if s.shape != r.shape:
        raise ValueError(f"success and had_reversal differ in length: {s.size} vs {r.size}")
    if task in NO_RECOVERY_TASKS or not r.any():
        return None
    return float(s[r].mean())


def compute_efficiency(rate: float, train_steps: float) -> float:
    """rate / (train_steps + 1) (the paper adds one so SSR's 0 train steps is defined)."""
    if train_steps < 0:
        raise ValueError(f"train_steps must be >= 0; got {train_steps}")
    return float(rate) / (float(train_steps) + 1.0)


def sample_efficiency(rate: float, annotated_actions: float) -> float:
    """rate / annotated_actions; NaN when there are no annotated actions."""
    if annotated_actions < 0:
        raise ValueError(f"annotated_actions must be >= 0; got {annotated_actions}")
    return math.nan if annotated_actions == 0 else float(rate) / float(annotated_actions)


def mcnemar_exact(a_success: Sequence[bool], b_success: Sequence[bool]) -> tuple[int, int, float]:
    """Exact McNemar test on paired outcomes: (b01, b10, two-sided p).

    b01 counts pairs where A failed and B succeeded, b10 where A succeeded and B failed; p is
    the binomial test of b10 among the b01 + b10 discordant pairs (1.0 when there are none).
    """
    a, b = _bool_array(a_success, "a_success"), _bool_array(b_success, "b_success")
    if a.shape != b.shape:
        raise ValueError(f"paired arrays differ in length: {a.size} vs {b.size}")
    b01, b10 = int((~a & b).sum()), int((a & ~b).sum())
    p = 1.0 if b01 + b10 == 0 else float(binomtest(b10, b01 + b10, 0.5).pvalue)
    return b01, b10, p


def holm(pvalues: Sequence[float]) -> np.ndarray:
    """Holm step-down adjusted p-values, in the input order."""
    p = np.asarray(pvalues, dtype=float)
    if p.ndim != 1 or np.isnan(p).any() or ((p < 0) | (p > 1)).any():
        raise ValueError(f"holm needs a 1-D array of p-values in [0, 1]; got {p}")
    m = p.size
    order = np.argsort(p, kind="stable")
    adj = np.minimum(1.0, np.maximum.accumulate(p[order] * (m - np.arange(m))))
    out = np.empty(m)
    out[order] = adj
    return out


# --- per-cell summaries ----------------------------------------------------------------------
SUMMARY_COLUMNS = ("method", "task", "env", "trials", "successes", "success_rate",
                   "success_ci_low", "success_ci_high", "action_efficiency", "progress",
                   "progress_se", "reversal_trials", "recovered", "recovery", "train_steps",
                   "annotated_actions")


def _cell(g: pd.DataFrame, task: str) -> dict:
    n, k = len(g), int(g["success"].sum())
    lo, hi = wilson_interval(k, n)
    prog, se = progress_mean_se(g["max_progress"].to_numpy())
    return dict(trials=n, successes=k, success_rate=k / n, success_ci_low=lo, success_ci_high=hi,
                action_efficiency=action_efficiency(g["n_actions"].to_numpy(),
                                                    g["ideal_actions"].to_numpy()),
                progress=prog, progress_se=se, reversal_trials=int(g["had_reversal"].sum()),
                recovered=int((g["success"] & g["had_reversal"]).sum()),
                recovery=recovery(g["success"].to_numpy(), g["had_reversal"].to_numpy(), task),
                train_steps=float(g["train_steps"].mean()),
                annotated_actions=float(g["annotated_actions"].mean()))


def summarize_trials(df: pd.DataFrame) -> pd.DataFrame:
    """Table 2 values per (method, task, env) from per-trial rows (validated first).

    A recovery of None (unstack, or no reversal) is NaN in the returned frame.
    """
    from analysis.io import validate_trials  # local: io imports this module

    df = validate_trials(df)
    rows = [dict(method=m, task=t, env=e, **_cell(g, t))
            for (m, t, e), g in df.groupby(["method", "task", "env"], sort=False)]
    return pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS))


def average_over_tasks(cells: pd.DataFrame) -> dict:
    """Average per-task summary rows (of one method and env) into one Table 4 style row."""
    if cells.empty:
        raise ValueError("average_over_tasks needs at least one per-task row")
    n = int(cells["trials"].sum())
    rate = float(cells["success_rate"].mean())
    lo, hi = wilson_interval(rate * n, n)
    se = cells["progress_se"].to_numpy(dtype=float)
    rec = [r for r in cells["recovery"] if r is not None and not pd.isna(r)]
    return dict(tasks=len(cells), trials=n, successes=int(cells["successes"].sum()),
                success_rate=rate, success_ci_low=lo, success_ci_high=hi,
                action_efficiency=float(cells["action_efficiency"].mean()),
                progress=float(cells["progress"].mean()),
                progress_se=float(math.sqrt((se ** 2).sum()) / len(se)),
                reversal_trials=int(cells["reversal_trials"].sum()),
                recovered=int(cells["recovered"].sum()),
                recovery=float(np.mean(rec)) if rec else None)


def efficiency_columns(success: float, progress: float, train_steps: float,
                       annotated_actions: float) -> dict[str, float]:
    """Table 4's compute and sample efficiency columns."""
    return dict(success_per_train_step=compute_efficiency(success, train_steps),
                progress_per_train_step=compute_efficiency(progress, train_steps),
                success_per_annotated_action=sample_efficiency(success, annotated_actions),
                progress_per_annotated_action=sample_efficiency(progress, annotated_actions))
