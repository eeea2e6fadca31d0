"""The one implementation of every evaluation metric (paper Sec. C.2, DESIGN.md "Contracts").

Pure functions of arrays (numpy/scipy only; nothing here reads files or knows about pandas
frames): ``analysis/io.py`` validates rows with them and ``analysis/summary.py`` applies them per
table cell. All rates are fractions in [0, 1]. Conventions chosen here:

- progress SE with one trial is NaN (the sample standard deviation is undefined), not 0.
- recovery is None for unstack (no notion of recovery) and when no trial reversed.
- sample efficiency with 0 annotated actions is NaN (undefined), not inf.
- Wilson bounds are clamped to [0, p] and [p, 1], so an interval never excludes its estimate
  (at 0 or n of n successes rounding would put a bound a hair outside).
- Every rate metric is a ratio of per-trial sums (:func:`metric_terms`): success and progress
  are means, action efficiency is sum(ideal) / sum(max(n_actions, ideal)), recovery is the mean
  success of the trials that reversed.

Intervals over training runs (:func:`seed_bootstrap`): the data are strata (tasks) of policy
seeds of trials. The estimate is the mean over strata of the mean over seeds of each seed's
ratio. The interval is a stratified two-level bootstrap (Agarwal et al. 2021 stratify over tasks;
here each task's seeds are resampled, then the trials inside every drawn seed), percentile
method, with ``scipy.stats.bootstrap`` drawing the seeds and the statistic drawing the trials.
With one seed per stratum it is scipy's one-level BCa bootstrap over trials (stratified by
task). rliable is not used: it is not installed, its last release (1.2.0, 2024) pulls arch,
statsmodels, seaborn and absl into this environment, and its ``StratifiedBootstrap`` resamples
runs only, never the episodes inside a run. Resamples use a fixed seed, so tables are
reproducible to the byte.
"""
from __future__ import annotations

import math
import warnings
from typing import Optional, Sequence, Union

import numpy as np
from scipy.stats import binomtest, bootstrap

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
    return min(max(0.0, centre - half), p), max(min(1.0, centre + half), p)


def action_efficiency(n_actions: Sequence[int], ideal: Union[int, Sequence[int]]) -> float:
    """ideal x trials / sum over trials of max(n_actions, ideal); ideal may be per trial."""
    n = np.asarray(n_actions, dtype=float)
    if n.ndim != 1 or n.size == 0:
        raise ValueError(f"action_efficiency needs a non-empty 1-D n_actions; got shape {n.shape}")
    return ratio(*efficiency_terms(n, ideal))


def efficiency_terms(n_actions: Sequence[int], ideal: Union[int, Sequence[int]]
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Per-trial (ideal, max(n_actions, ideal)): action efficiency is the ratio of their sums."""
    n = np.asarray(n_actions, dtype=float)
    i = np.broadcast_to(np.asarray(ideal, dtype=float), n.shape)
    if (n < 0).any() or (i < 1).any():
        raise ValueError("action_efficiency needs n_actions >= 0 and ideal >= 1")
    return i.copy(), np.maximum(n, i)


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




# --- rate metrics as ratios of per-trial sums ------------------------------------------------
RATE_METRICS = ("success_rate", "action_efficiency", "progress", "recovery")
Terms = tuple[np.ndarray, np.ndarray]  # per-trial (numerator, denominator), both (n,), den > 0


def ratio(num: np.ndarray, den: np.ndarray) -> float:
    """sum(num) / sum(den) of one trial set."""
    return float(np.sum(num) / np.sum(den))


def metric_terms(metric: str, task: str, success: Sequence[bool], n_actions: Sequence[int],
                 ideal: Sequence[int], max_progress: Sequence[int],
                 had_reversal: Sequence[bool]) -> Optional[Terms]:
    """The (num, den) per-trial arrays whose ratio of sums is ``metric`` for one trial set.

    success_rate: (success, 1); action_efficiency: :func:`efficiency_terms`; progress:
    (max_progress / 4, 1); recovery: (success, 1) over the trials that reversed only, None when
    :func:`recovery` is None. All arrays are (n,) for the n trials (the reversed ones for
    recovery), with n >= 1.
    """
    s = _bool_array(success, "success")
    if s.size == 0:
        raise ValueError("metric_terms needs at least one trial")
    ones = np.ones(s.size)
    if metric == "success_rate":
        return s.astype(float), ones
    if metric == "action_efficiency":
        return efficiency_terms(n_actions, ideal)
    if metric == "progress":
        progress_mean_se(max_progress)  # validates the range
        return np.asarray(max_progress, dtype=float) / MAX_PROGRESS, ones
    if metric == "recovery":
        r = _bool_array(had_reversal, "had_reversal")
        if recovery(s, r, task) is None:
            return None
        return s[r].astype(float), np.ones(int(r.sum()))
    raise ValueError(f"unknown metric {metric!r}; expected one of {RATE_METRICS}")


# --- intervals over policy seeds and trials --------------------------------------------------
N_RESAMPLES = 2000
BOOTSTRAP_SEED = 0
Strata = Sequence[Sequence[Terms]]  # strata[t][s] = terms of task t, policy seed s


def _check_strata(strata: Strata) -> list[list[Terms]]:
    out = []
    for t, seeds in enumerate(strata):
        seeds = [(np.asarray(n, float), np.asarray(d, float)) for n, d in seeds]
        if not seeds:
            raise ValueError(f"stratum {t} has no seeds")
        for s, (n, d) in enumerate(seeds):
            if n.ndim != 1 or n.shape != d.shape or n.size == 0:
                raise ValueError(f"stratum {t} seed {s}: num and den must be equal non-empty 1-D "
                                 f"arrays; got {n.shape} and {d.shape}")
            if (d <= 0).any():
                raise ValueError(f"stratum {t} seed {s}: every denominator must be > 0")
        out.append(seeds)
    if not out:
        raise ValueError("seed_bootstrap needs at least one stratum")
    return out


def seed_estimate(strata: Strata) -> float:
    """Mean over strata of the mean over seeds of each seed's ratio of sums."""
    return float(np.mean([np.mean([ratio(n, d) for n, d in seeds]) for seeds in strata]))


def _resampled_ratio(num: np.ndarray, den: np.ndarray, k: int, rng: np.random.Generator
                     ) -> np.ndarray:
    """(k,) ratios of k independent resamples (with replacement) of one seed's trials."""
    draws = rng.integers(0, num.size, size=(k, num.size))
    return num[draws].sum(-1) / den[draws].sum(-1)


def seed_bootstrap(strata: Strata, confidence: float = 0.95, n_resamples: int = N_RESAMPLES,
                   seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float, float]:
    """(estimate, low, high, standard error) of :func:`seed_estimate` (module docstring).

    strata[t][s] = (num, den) per-trial arrays of task t's policy seed s (:func:`metric_terms`).
    One seed per stratum: one-level BCa over each stratum's trials (percentile when BCa is
    degenerate). Otherwise two-level percentile: the seeds of each stratum with two or more are
    drawn with replacement, then the trials inside each drawn seed. A stratum of one trial (or
    one seed of one trial) adds no spread; when nothing can be resampled (one seed of one trial
    in every stratum) the bounds and SE are NaN. low <= estimate <= high always holds (clamped).
    """
    strata = _check_strata(strata)
    est = seed_estimate(strata)
    two_level = any(len(seeds) > 1 for seeds in strata)
    inner = np.random.default_rng(seed + 1)

    if two_level:
        varied = [t for t, seeds in enumerate(strata) if len(seeds) > 1]
        data = tuple(np.arange(len(strata[t])) for t in varied)

        def statistic(*idx: np.ndarray, axis: int = -1) -> np.ndarray:
            lead = idx[0].shape[:-1]
            b = int(np.prod(lead))
            total = np.zeros(b)
            drawn = dict(zip(varied, idx))
            for t, seeds in enumerate(strata):
                if t not in drawn:  # one seed: resample its trials only
                    total += _resampled_ratio(*seeds[0], b, inner)
                    continue
                pick = drawn[t].reshape(b, -1)
                vals = np.empty(pick.shape)
                for j in range(pick.shape[1]):
                    for s, (n, d) in enumerate(seeds):
                        rows = pick[:, j] == s
                        if rows.any():
                            vals[rows, j] = _resampled_ratio(n, d, int(rows.sum()), inner)
                total += vals.mean(-1)
            return (total / len(strata)).reshape(lead)
        res = bootstrap(data, statistic, n_resamples=n_resamples, confidence_level=confidence,
                        method="percentile", vectorized=True, rng=seed)
    else:
        terms = [seeds[0] for seeds in strata]
        varied = [t for t, (n, _) in enumerate(terms) if n.size > 1]
        if not varied:  # single trials: nothing to resample
            return est, math.nan, math.nan, math.nan
        fixed = sum(ratio(*terms[t]) for t in range(len(terms)) if t not in varied)

        def statistic(*idx: np.ndarray, axis: int = -1) -> np.ndarray:
            out = fixed
            for t, i in zip(varied, idx):
                n, d = terms[t]
                out = out + n[i].sum(axis) / d[i].sum(axis)
            return out / len(terms)
        data = tuple(np.arange(terms[t][0].size) for t in varied)
        res = None
        for method in ("BCa", "percentile"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # degenerate BCa: NaN, then percentile
                res = bootstrap(data, statistic, n_resamples=n_resamples, vectorized=True,
                                confidence_level=confidence, method=method, rng=seed)
            if np.isfinite(res.confidence_interval.low):
                break
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return est, min(lo, est), max(hi, est), float(res.standard_error)


def seed_sd(values: Sequence[Optional[float]]) -> float:
    """Sample SD (ddof=1) of the finite per-seed values; NaN with fewer than two."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    return float(v.std(ddof=1)) if v.size > 1 else math.nan


def performance_profile(scores: Sequence[float], taus: Sequence[float]) -> np.ndarray:
    """Fraction of runs whose score exceeds each threshold: out[i] = mean(scores > taus[i]).

    scores: (runs,) one score per run (here a (task, policy seed)'s success rate); as in
    rliable's performance profiles (Agarwal et al. 2021, Fig. 4), a run counts strictly above.
    """
    s = np.asarray(scores, dtype=float)
    if s.ndim != 1 or s.size == 0 or not np.isfinite(s).all():
        raise ValueError(f"performance_profile needs a non-empty 1-D array of finite scores; "
                         f"got {s!r}")
    return (s[None, :] > np.asarray(taus, dtype=float)[:, None]).mean(axis=1)
