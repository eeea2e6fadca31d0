"""The one implementation of every evaluation metric (paper Sec. C.2; docs/architecture.md).

Pure functions of arrays (numpy/scipy only; nothing here reads files or knows about pandas
frames): ``analysis/loading.py`` validates rows with them and ``analysis/summary.py`` applies
them per table cell. All rates are fractions in [0, 1]. Conventions chosen here:

- progress SE with one trial is NaN (the sample standard deviation is undefined), not 0.
- recovery is None for unstack (no notion of recovery) and when no trial reversed.
- sample efficiency with 0 annotated actions is NaN (undefined), not inf.
- Wilson bounds are clamped to [0, p] and [p, 1], so an interval never excludes its estimate
  (at 0 or n of n successes rounding would put a bound a hair outside).
- A trial's progress score (:func:`scored_max_progress`, applied by ``analysis.loading`` when it
  validates rows; records keep the raw maximum) follows the original's test statistics by
  default ("original": the maximum progress after the trial's actions, an unstack trial of one
  action scores 1, a failed unstack trial that read 4 scores its second-to-last reading); the
  "project" rule instead scores a topple with the progress before the toppling action
  (docs/original_protocol.md).
- Every rate metric is a ratio of per-trial sums (:func:`metric_terms`): success and progress
  are means, action efficiency is sum(ideal) / sum(max(n_actions, ideal)), recovery is the mean
  success of the trials that reversed.

Metrics as objects (:class:`Metric`, registered in :data:`METRICS` in the tables' column order):
a metric is its name and label, its per-trial terms, its interval estimator (which takes the
metric as a callable, as rliable's estimators take the aggregate) and how a table cell shows it.
Summaries, tables, the CSV/JSON and Figure 6 read every metric from the registry, so a new metric
is one ``register(Metric(...))``. Here: success (Wilson with one seed), action efficiency
(bootstrap), progress (+- SE with one seed) and recovery (Wilson in a cell with one seed).

Intervals over training runs (:func:`seed_bootstrap`): the data are strata (tasks) of policy
seeds of trials, and trial i of a task is the same scene for every seed (seeds and scenes are
crossed factors). The estimate is the mean over strata of the mean over seeds of each seed's
ratio. The interval is a crossed ("pigeonhole", Owen 2007) bootstrap, percentile method: the
scene indices are drawn with replacement in each task (a task's scenes are its own), the policy
seeds are drawn with replacement once per resample and shared by every task, and every drawn
seed is scored on the drawn scenes. Resampling trials separately inside each seed would treat
one hard scene as three independent trials and make the interval too narrow; the crossed draw
keeps scene difficulty shared, and is slightly conservative.

Why one seed draw for every task: seed k of a method is one training campaign, and its tasks
are not independent runs. SSR's fold t at seed k matches with the ``spotq-<task>-s<k>``
checkpoints of the other three tasks, so every fold of seed k shares checkpoints (and the
fine-tuned SSR-CCD-ft starts from them); TransporterNet's seed k seeds torch with k in every
fold, so its folds share their initial weights and sampling stream. SPOT-Q's runs are seeded
per task and are the closest to independent, but they are the very checkpoints SSR shares. The
joint draw is right whatever the dependence: its spread is the per-task spread plus the
tasks' covariance over seeds, which is zero on average when the runs are independent, whereas
drawing seeds per task (the earlier rule, ``joint_seeds=False``) drops that covariance and is
too narrow when a seed is good or bad on every task at once (SSR-CCD in results/cpu: per-seed
averages with SD 0.071, against 0.053 were its tasks independent). So every method gets the
joint draw, one rule for every row. Seeds are matched across tasks by their label (the policy
seed); a task that ran none of a replicate's drawn seeds leaves that replicate out, as a
stratum left empty does. With three seeds there are only 10 distinct seed draws, so the
interval is coarse (see the README's Results). With one seed per stratum it is scipy's
one-level BCa bootstrap over trials (stratified by task), as before seeds existed. Neither
``scipy.stats.bootstrap`` nor rliable resamples crossed factors
(rliable's ``StratifiedBootstrap`` resamples runs only, never the episodes inside a run; it is
not installed and its last release, 1.2.0 of 2024, pulls arch, statsmodels, seaborn and absl),
so the crossed draw is done here with numpy. Resamples use a fixed seed, so tables are
reproducible to the byte; the draw order (the first task's scenes, then the seeds, then the
other tasks' scenes) keeps every one-task cell's interval as it was under the per-task rule.

Paired tests over several seeds (:func:`clustered_sign_test`): the pairs (seed, scene) of one
scene are not independent, so the unit is the scene: d_i = (seeds where A alone succeeded) -
(seeds where B alone succeeded) on scene i, and the exact sign-flip test of sum(d_i). With one
seed it is exactly the two-sided exact McNemar test.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence, Union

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
    return mean_se(p / MAX_PROGRESS)


def mean_se(values: Sequence[float]) -> tuple[float, float]:
    """(mean, SE) of (n,) values, n >= 1; SE = std(ddof=1) / sqrt(n), NaN for a single value."""
    f = np.asarray(values, dtype=float)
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


PROGRESS_SCORING = ("original", "project")


def scored_max_progress(rule: str, task: str, progress_seq: Sequence[int], success: bool,
                        raw_max: int, initial: int | None = None, toppled: bool = False) -> int:
    """The progress a trial is scored with (one of ``max_progress``'s readings).

    progress_seq: the progress after each action; raw_max: the recorded maximum (the initial
    progress included); initial: the progress before the first action (None: unknown);
    toppled: the trial ended in a topple.

    "original" (the original's test statistics, docs/original_protocol.md): the maximum of the
    readings after each action (the starting scene's own progress is not credited); for unstack,
    a trial of one action scores 1 (it ended at once: an immediate topple), and a failed trial
    whose maximum is 4 scores its second-to-last reading (a toppled tower reads as unstacked).
    "project" (this harness's earlier rule): a topple scores the maximum before the toppling
    action (the initial progress included, else 1); every other trial its raw maximum.
    Trials without actions score ``raw_max`` under both rules.
    """
    seq = [int(v) for v in progress_seq]
    if rule == "project":
        if toppled and seq:
            return max([1 if initial is None else int(initial), *seq[:-1]])
        return int(raw_max)
    if rule != "original":
        raise ValueError(f"progress scoring {rule!r}: valid: {', '.join(PROGRESS_SCORING)}")
    if not seq:
        return int(raw_max)
    if task == "unstack" and len(seq) == 1:
        return 1
    best = max(seq)
    if task == "unstack" and not success and best == MAX_PROGRESS:
        return seq[-2]
    return best


def detect_reversal(progress_seq: SeqLike, initial: int | None = None) -> bool:
    """True when progress drops from one action to the next (any drop is a reversal).

    progress_seq holds the progress after each action; ``initial`` (the progress before the
    first action) is prepended when given, so a first action that undoes progress counts.
    """
    seq = parse_progress_seq(progress_seq) if isinstance(progress_seq, str) else tuple(progress_seq)
    if initial is not None:
        seq = (initial,) + seq
    return any(b < a for a, b in zip(seq, seq[1:]))


def recovery(success: Sequence[bool], had_reversal: Sequence[bool], task: str) -> float | None:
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


def paired_difference_interval(b01: int, b10: int, n: int, confidence: float = 0.95
                               ) -> tuple[float, float, float]:
    """(difference, low, high) of two paired success rates, B's minus A's, as fractions.

    b01: pairs where only B succeeded, b10: only A; n: every pair. The difference is
    (b01 - b10) / n; the interval is exact given the m = b01 + b10 discordant pairs: the
    Clopper-Pearson interval [t_lo, t_hi] of B's share b01 / m, as m / n * (2 t - 1). It is the
    interval that inverts :func:`mcnemar_exact`, so it excludes 0 exactly when that p is below
    1 - confidence. With no discordant pair it is (0, 0, 0).
    """
    if min(b01, b10) < 0 or b01 + b10 > n:
        raise ValueError(f"paired counts need 0 <= b01, b10 and b01 + b10 <= n; got {b01}, {b10}, "
                         f"n={n}")
    m = b01 + b10
    if m == 0:
        return 0.0, 0.0, 0.0
    ci = binomtest(b01, m).proportion_ci(confidence, method="exact")
    return (b01 - b10) / n, m / n * (2 * ci.low - 1), m / n * (2 * ci.high - 1)


def clustered_sign_test(diffs: Sequence[int]) -> float:
    """Exact two-sided sign-flip test of sum(diffs) = 0 with each scene as one unit.

    diffs: (scenes,) integers, d_i = (seeds where A alone succeeded on scene i) - (seeds where
    B alone did). Under the null every d_i is as likely +|d_i| as -|d_i|, independently; p is
    P(|sum of those| >= |observed sum|), computed exactly by convolving the scenes' two-point
    distributions. With one seed (|d_i| <= 1) it equals :func:`mcnemar_exact`'s p.
    """
    d = np.asarray(diffs)
    if d.ndim != 1 or (d.size and not np.issubdtype(d.dtype, np.integer)):
        raise ValueError(f"clustered_sign_test needs a 1-D array of integers; got {d!r}")
    mags = np.abs(d[d != 0]).astype(int)
    if mags.size == 0:
        return 1.0
    top = int(mags.sum())
    dist = np.zeros(2 * top + 1)  # dist[k] = P(sum = k - top)
    dist[top] = 1.0
    for m in mags:
        dist = 0.5 * (np.roll(dist, m) + np.roll(dist, -m))  # no wrap: |partial sum| <= top
    observed = abs(int(d.sum()))
    values = np.abs(np.arange(-top, top + 1))
    return float(min(1.0, dist[values >= observed].sum()))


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
Terms = tuple[np.ndarray, np.ndarray]  # per-trial (numerator, denominator), both (n,), den > 0


def ratio(num: np.ndarray, den: np.ndarray) -> float:
    """sum(num) / sum(den) of one trial set."""
    return float(np.sum(num) / np.sum(den))


def metric_cells(metric: str, task: str, success: Sequence[bool], n_actions: Sequence[int],
                 ideal: Sequence[int], max_progress: Sequence[int],
                 had_reversal: Sequence[bool]) -> Terms | None:
    """Per-trial (num, den) of the registered metric named ``metric`` (:data:`METRICS`), one
    entry per given trial, (n,) each.

    success_rate: (success, 1); action_efficiency: :func:`efficiency_terms`; progress:
    (max_progress / 4, 1); recovery: (success, 1) on the trials that reversed and (0, 0) on the
    others (they do not count), None when :func:`recovery` is None. Keeping every trial keeps
    the arrays of several seeds aligned by scene (the crossed bootstrap needs that). A metric
    that reads other columns is called with them directly (:class:`Metric`).
    """
    if _bool_array(success, "success").size == 0:
        raise ValueError("metric_cells needs at least one trial")
    trials = dict(success=success, n_actions=n_actions, ideal_actions=ideal,
                  max_progress=max_progress, had_reversal=had_reversal)
    return metric_named(metric)(trials, task)


def metric_terms(metric: str, task: str, success: Sequence[bool], n_actions: Sequence[int],
                 ideal: Sequence[int], max_progress: Sequence[int],
                 had_reversal: Sequence[bool]) -> Terms | None:
    """The (num, den) per-trial arrays whose ratio of sums is ``metric``: the trials of
    :func:`metric_cells` that count (den > 0; for recovery the reversed ones), (n,) with n >= 1.
    """
    cells = metric_cells(metric, task, success, n_actions, ideal, max_progress, had_reversal)
    return None if cells is None else counting(*cells)


def counting(num: np.ndarray, den: np.ndarray) -> Terms:
    """The entries of per-trial (num, den) that count (den > 0), (n,) each."""
    keep = den > 0
    return num[keep], den[keep]


# --- intervals over policy seeds and trials --------------------------------------------------
N_RESAMPLES = 2000
BOOTSTRAP_SEED = 0
Strata = Sequence[Sequence[Terms]]  # strata[t][s] = terms of task t, policy seed s, by scene


def _check_strata(strata: Strata) -> list[np.ndarray]:
    """Each stratum as a (2, seeds, scenes) array of (num, den); seeds share the scene axis."""
    out = []
    for t, seeds in enumerate(strata):
        seeds = [(np.asarray(n, float), np.asarray(d, float)) for n, d in seeds]
        if not seeds:
            raise ValueError(f"stratum {t} has no seeds")
        for s, (n, d) in enumerate(seeds):
            if n.ndim != 1 or n.shape != d.shape or n.size == 0:
                raise ValueError(f"stratum {t} seed {s}: num and den must be equal non-empty 1-D "
                                 f"arrays; got {n.shape} and {d.shape}")
            if (d < 0).any() or not d.sum() > 0:
                raise ValueError(f"stratum {t} seed {s}: every denominator must be > 0 (or 0 "
                                 "for a trial that does not count, with at least one that does)")
        sizes = {n.size for n, _ in seeds}
        if len(sizes) > 1:
            raise ValueError(f"stratum {t}: the seeds' arrays must be aligned by scene (one entry "
                             f"per scene, den 0 where a seed has no trial); got lengths "
                             f"{sorted(sizes)}")
        out.append(np.stack([np.stack([n for n, _ in seeds]), np.stack([d for _, d in seeds])]))
    if not out:
        raise ValueError("seed_bootstrap needs at least one stratum")
    return out


def seed_estimate(strata: Strata) -> float:
    """Mean over strata of the mean over seeds of each seed's ratio of sums."""
    return float(np.mean([np.mean([ratio(n, d) for n, d in seeds]) for seeds in strata]))


def align_by_scene(per_seed: Sequence[tuple[Sequence[int], Terms]]) -> list[Terms]:
    """Put each seed's per-trial (num, den) on one scene axis: the sorted union of trial indices.

    per_seed: [(trial indices (n_s,), (num, den) (n_s,) each)] for the seeds of one task.
    Returns [(num, den) (N,) each] with (0, 0) where a seed did not run a scene.
    """
    scenes = np.unique(np.concatenate([np.asarray(i, int) for i, _ in per_seed]))
    out = []
    for idx, (n, d) in per_seed:
        idx = np.asarray(idx, int)
        if np.unique(idx).size != idx.size:
            raise ValueError(f"a seed lists a trial index twice: {idx.tolist()}")
        pos = np.searchsorted(scenes, idx)
        num, den = np.zeros(scenes.size), np.zeros(scenes.size)
        num[pos], den[pos] = n, d
        out.append((num, den))
    return out


def seed_bootstrap(strata: Strata, confidence: float = 0.95, n_resamples: int = N_RESAMPLES,
                   seed: int = BOOTSTRAP_SEED, seed_labels: Sequence[Sequence[int]] | None = None,
                   joint_seeds: bool = True) -> tuple[float, float, float, float]:
    """(estimate, low, high, standard error) of :func:`seed_estimate` (module docstring).

    strata[t][s] = (num, den) of task t's policy seed s, (N_t,) each and aligned by scene
    (:func:`metric_cells`, :func:`align_by_scene`); den 0 marks a trial that does not count.
    seed_labels[t][s]: the policy seed of strata[t][s] (None: its position s, i.e. the s-th
    seed of every task is one training campaign). One seed per stratum: one-level BCa over each
    stratum's counting trials (percentile when BCa is degenerate). Otherwise the crossed
    percentile bootstrap: per stratum the scenes are drawn with replacement; the seeds are drawn
    once per replicate over every label and shared by the strata (``joint_seeds``; False: drawn
    per stratum, the earlier rule), and every drawn seed is scored on the drawn scenes. A drawn
    seed with no counting trial among the drawn scenes (recovery) is left out of that
    replicate's seed mean; a replicate where that, or a stratum that ran none of the drawn
    seeds, leaves a stratum empty is dropped. When nothing can be resampled (one trial
    everywhere) the bounds and SE are NaN. low <= estimate <= high always holds (clamped).
    """
    cubes = _check_strata(strata)
    labels = _check_labels(cubes, seed_labels)
    est = seed_estimate(strata)
    if any(c.shape[1] > 1 for c in cubes):
        return _crossed_bootstrap(cubes, labels, est, confidence, n_resamples, seed, joint_seeds)
    terms = [counting(c[0, 0], c[1, 0]) for c in cubes]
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


def _check_labels(cubes: list[np.ndarray], seed_labels: Sequence[Sequence[int]] | None
                  ) -> list[list[int]]:
    """Each stratum's seed labels (default: positions), one distinct label per seed."""
    if seed_labels is None:
        return [list(range(c.shape[1])) for c in cubes]
    labels = [[int(s) for s in own] for own in seed_labels]
    if len(labels) != len(cubes):
        raise ValueError(f"seed_labels has {len(labels)} strata, the data {len(cubes)}")
    for t, (own, cube) in enumerate(zip(labels, cubes)):
        if len(own) != cube.shape[1] or len(set(own)) != len(own):
            raise ValueError(f"stratum {t}: seed_labels must name each of its {cube.shape[1]} "
                             f"seeds once; got {own}")
    return labels


def _crossed_bootstrap(cubes: list[np.ndarray], labels: list[list[int]], est: float,
                       confidence: float, n_resamples: int, seed: int, joint_seeds: bool
                       ) -> tuple[float, float, float, float]:
    """The several-seed branch of :func:`seed_bootstrap`; cubes[t] is (2, seeds, scenes)."""
    rng = np.random.default_rng(seed)
    pool = sorted({s for own in labels for s in own})  # every policy seed of the cell
    shared = None  # (B, len(pool)): the joint draw, made after the first stratum's scenes
    total = np.zeros(n_resamples)
    for cube, own in zip(cubes, labels):
        num, den = cube  # (S, N) each
        n_seeds, n_scenes = num.shape
        scene_counts = rng.multinomial(n_scenes, np.full(n_scenes, 1 / n_scenes), n_resamples)
        if not joint_seeds:
            seed_counts = rng.multinomial(n_seeds, np.full(n_seeds, 1 / n_seeds), n_resamples)
        else:
            if shared is None:
                shared = rng.multinomial(len(pool), np.full(len(pool), 1 / len(pool)), n_resamples)
            seed_counts = shared[:, [pool.index(s) for s in own]]
        dsum = scene_counts @ den.T  # (B, S): each seed's denominator on the drawn scenes
        counts = dsum > 0
        vals = np.divide(scene_counts @ num.T, dsum, out=np.zeros_like(dsum), where=counts)
        weight = seed_counts * counts
        wsum = weight.sum(1)
        with np.errstate(invalid="ignore", divide="ignore"):
            total += np.where(wsum > 0, (weight * vals).sum(1) / wsum, np.nan)
    reps = total[np.isfinite(total)] / len(cubes)
    if reps.size < 2:
        return est, math.nan, math.nan, math.nan
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(reps, [alpha, 1 - alpha])
    return est, min(float(lo), est), max(float(hi), est), float(reps.std(ddof=1))


def seed_sd(values: Sequence[float | None]) -> float:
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


# --- metrics as objects: one definition each, in one registry --------------------------------
Trials = Mapping[str, Sequence]  # one seed's trials of one task: column -> (n,) values (rows)
Cell = Mapping[str, Mapping[int, Trials]]  # task -> policy seed -> its trials ("trial" column too)
Estimate = tuple[float, float, float, float]  # (value, low, high, standard error); NaN: not given
NO_ESTIMATE: Estimate = (math.nan, math.nan, math.nan, math.nan)


def several_seeds(cell: Cell) -> bool:
    """A task of the cell has more than one policy seed."""
    return any(len(seeds) > 1 for seeds in cell.values())


def _bootstrap(metric: "Metric", cell: Cell) -> Estimate:
    strata, labels = metric.labelled_strata(cell)
    return seed_bootstrap(strata, seed_labels=labels) if strata else NO_ESTIMATE


def bootstrap_estimate(metric: "Metric", cell: Cell) -> Estimate:
    """:func:`seed_bootstrap` of the metric's strata (:meth:`Metric.strata`): the one-level BCa
    over trials with one seed, the crossed seed x scene bootstrap with several. NaN throughout
    where the metric is defined for no task."""
    return _bootstrap(metric, cell)


def wilson_estimate(metric: "Metric", cell: Cell) -> Estimate:
    """A proportion's Wilson interval with one policy seed, else :func:`bootstrap_estimate`.

    The counting trials' num and den must be 0 or 1 (successes among trials). One task: the
    Wilson interval of the count; several: at n = every counting trial and k = value x n (the
    value, a mean of per-task rates over equal trial counts, read as a pooled proportion). SE NaN.
    """
    return _wilson(metric, cell, averages=True)


def cell_wilson_estimate(metric: "Metric", cell: Cell) -> Estimate:
    """:func:`wilson_estimate` for one task with one seed, else :func:`bootstrap_estimate`: an
    average over tasks of ratios with very different denominators (recovery: the reversed trials
    of each task) is not a pooled proportion. In a cell the Wilson interval stays informative
    where a bootstrap collapses (0 of 7 resamples to [0, 0])."""
    return _wilson(metric, cell, averages=False)


def _wilson(metric: "Metric", cell: Cell, averages: bool) -> Estimate:
    strata = metric.strata(cell)
    if not strata or several_seeds(cell) or (len(cell) > 1 and not averages):
        return _bootstrap(metric, cell)
    num, den = (np.concatenate(x) for x in zip(*(counting(*seeds[0]) for seeds in strata)))
    if not (np.isin(num, (0, 1)).all() and np.isin(den, (0, 1)).all()):
        raise ValueError(f"{metric.name}: a Wilson interval needs num and den of 0 or 1 per trial")
    value, k, n = seed_estimate(strata), int(num.sum()), int(den.sum())
    low, high = wilson_interval(k, n) if len(cell) == 1 else wilson_interval(value * n, n)
    return value, low, high, math.nan


def se_estimate(metric: "Metric", cell: Cell) -> Estimate:
    """A mean of per-trial values (den 1) +- its standard error, without bounds (NaN).

    One policy seed: :func:`mean_se` of one task's trials, sqrt(sum SE_t^2) / T over T tasks;
    several seeds: :func:`bootstrap_estimate` (the SE of the crossed bootstrap).
    """
    strata = metric.strata(cell)
    if not strata or several_seeds(cell):
        return _bootstrap(metric, cell)
    se = []
    for task, seeds in cell.items():
        for trials in seeds.values():
            terms = metric(trials, task)
            if terms is None:
                continue
            num, den = counting(*terms)
            if not (den == 1).all():
                raise ValueError(f"{metric.name}: a standard error of per-trial values needs den 1")
            se.append(mean_se(num)[1])
    se = np.array(se)
    return (seed_estimate(strata), math.nan, math.nan,
            float(se[0]) if se.size == 1 else float(math.sqrt((se ** 2).sum()) / se.size))


@dataclass(frozen=True)
class Metric:
    """One rate metric: its per-trial terms, its interval, and how the tables show it.

    A cell's value is the mean over its tasks of the mean over their policy seeds of each seed's
    ratio sum(num) / sum(den) (:func:`seed_estimate` of :meth:`strata`); every estimator returns
    it with the uncertainty. A cell's rows carry the columns of :attr:`columns`; ``seed_values``
    and ``seed_sd`` carry the value per seed under ``name``.

    name: the value's column, e.g. "success_rate".
    label: its column heading in Tables 2, 4 and 5, e.g. "Trials".
    terms: ``terms(trials, task) -> (num, den)``, (n,) each, of one seed's trials of one task
        (``trials``: column -> (n,) values, validated rows); den 0 marks a trial that does not
        count; None where the metric is undefined for those trials (the value is then NaN).
    interval: ``interval(metric, cell) -> (value, low, high, se)``, the metric passed as a
        callable (:func:`bootstrap_estimate`, :func:`wilson_estimate`, :func:`se_estimate`).
    ci: stem of the interval's columns ``<ci>_ci_low`` and ``<ci>_ci_high``; "": the name;
        None: no interval columns (a metric shown +- its standard error).
    se: the column of its standard error, or None.
    counts: (column, count(trials) -> int) pairs over all of a cell's trials, e.g. recovery's
        reversed and recovered trials.
    short: its label in Figure 6 ("": label).
    shown: a table cell, a ``str.format`` template of ``{value}``, ``{interval}`` (" [low,
        high]" when both are known), ``{se}`` (formatted) and the row's columns (``{trials}``).
    shown_average: the template for an average over tasks ("": shown).
    missing: a cell's text when the value is undefined ("": the template, with "n/a").
    not_for: tasks where the metric has no meaning: their cell reads "–".
    """
    name: str
    label: str
    terms: Callable[[Trials, str], Terms | None]
    interval: Callable[["Metric", Cell], Estimate] = bootstrap_estimate
    ci: str | None = ""
    se: str | None = None
    counts: tuple[tuple[str, Callable[[Trials], int]], ...] = ()
    short: str = ""
    shown: str = "{value}{interval}"
    shown_average: str = ""
    missing: str = ""
    not_for: frozenset[str] = frozenset()

    def __call__(self, trials: Trials, task: str) -> Terms | None:
        """Per-trial (num, den) of one seed's trials of ``task`` (``terms``)."""
        return self.terms(trials, task)

    @property
    def ci_columns(self) -> tuple[str, ...]:
        """(low, high) columns of its interval; () without one."""
        if self.ci is None:
            return ()
        stem = self.ci or self.name
        return f"{stem}_ci_low", f"{stem}_ci_high"

    @property
    def columns(self) -> tuple[str, ...]:
        """Its columns in a table row, in order: the counts, the value, the interval, the SE."""
        return (*(c for c, _ in self.counts), self.name, *self.ci_columns,
                *((self.se,) if self.se else ()))

    def strata(self, cell: Cell) -> list[list[Terms]]:
        """strata[t][s]: the terms of each task's seeds where the metric is defined, aligned by
        trial (scene, :func:`align_by_scene`); tasks where no seed has it are left out."""
        return self.labelled_strata(cell)[0]

    def labelled_strata(self, cell: Cell) -> tuple[list[list[Terms]], list[list[int]]]:
        """(:meth:`strata`, labels): labels[t][s] is the policy seed of strata[t][s], so that
        :func:`seed_bootstrap` draws seed k of every task together."""
        out, labels = [], []
        for task, seeds in cell.items():
            have = [(s, trials["trial"], terms) for s, trials in seeds.items()
                    if (terms := self(trials, task)) is not None]
            if have:
                out.append(align_by_scene([(idx, terms) for _, idx, terms in have]))
                labels.append([int(s) for s, _, _ in have])
        return out, labels

    def seed_values(self, cell: Cell) -> dict[int, float | None]:
        """{seed: the mean over the tasks it ran of its ratio} for every seed of the cell, in
        order; None where the metric is defined for none of them."""
        out = {}
        for s in sorted({s for seeds in cell.values() for s in seeds}):
            v = [ratio(*terms) for task, seeds in cell.items() if s in seeds
                 and (terms := self(seeds[s], task)) is not None]
            out[s] = float(np.mean(v)) if v else None
        return out


METRICS: dict[str, Metric] = {}  # name -> metric, in the tables' column order


def register(metric: Metric) -> Metric:
    """Add ``metric`` to every table, after those registered before it; returns it."""
    if metric.name in METRICS:
        raise ValueError(f"a metric named {metric.name!r} is registered already")
    METRICS[metric.name] = metric
    return metric


def metric_named(name: str) -> Metric:
    """The registered metric ``name``; raises ValueError naming the registered ones."""
    if name not in METRICS:
        raise ValueError(f"unknown metric {name!r}; expected one of {tuple(METRICS)}")
    return METRICS[name]


def _success_terms(trials: Trials, task: str) -> Terms:
    s = _bool_array(trials["success"], "success")
    return s.astype(float), np.ones(s.size)


def _efficiency_terms(trials: Trials, task: str) -> Terms:
    return efficiency_terms(trials["n_actions"], trials["ideal_actions"])


def _progress_terms(trials: Trials, task: str) -> Terms:
    progress_mean_se(trials["max_progress"])  # validates the range
    p = np.asarray(trials["max_progress"], dtype=float)
    return p / MAX_PROGRESS, np.ones(p.size)


def _recovery_terms(trials: Trials, task: str) -> Terms | None:
    s = _bool_array(trials["success"], "success")
    r = _bool_array(trials["had_reversal"], "had_reversal")
    if recovery(s, r, task) is None:
        return None
    return (s & r).astype(float), r.astype(float)


def _reversal_trials(trials: Trials) -> int:
    return int(_bool_array(trials["had_reversal"], "had_reversal").sum())


def _recovered(trials: Trials) -> int:
    return int((_bool_array(trials["success"], "success")
                & _bool_array(trials["had_reversal"], "had_reversal")).sum())


SUCCESS = register(Metric("success_rate", "Trials", _success_terms, wilson_estimate, ci="success",
                          shown="{successes}/{trials} · {value}{interval}"))
ACTION_EFFICIENCY = register(Metric("action_efficiency", "Action Efficiency", _efficiency_terms,
                                    short="Efficiency"))
PROGRESS = register(Metric("progress", "Progress", _progress_terms, se_estimate, ci=None,
                           se="progress_se", shown="{value} ± {se}"))
RECOVERY = register(Metric(
    "recovery", "Recoveries", _recovery_terms, cell_wilson_estimate,
    counts=(("reversal_trials", _reversal_trials), ("recovered", _recovered)),
    shown="{value} ({recovered}/{reversal_trials}){interval}", shown_average="{value}{interval}",
    missing="no reversals", not_for=NO_RECOVERY_TASKS))
