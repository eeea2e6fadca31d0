"""Metrics against hand-computed values (analysis/metrics.py, analysis/summary.py); row
validation (analysis/loading.py)."""
from __future__ import annotations

import ast
import math

import numpy as np
import pandas as pd
import pytest

from analysis import metrics as M, summary as S
from analysis.loading import AnalysisWarning, TrialDataError, validate_trials
from conftest import REPO

IDEAL = {"stack": 6, "unstack": 6, "row": 4, "vertical_square": 6}


def trial(method: str, task: str, seq: list[int], success: bool, trial: int = 0,
          env: str = "sim", **kw) -> dict:
    """One per-trial row; progress_seq as a space-separated string."""
    row = dict(method=method, fold=task, task=task, env=env, trial=trial, seed=100 + trial,
               success=success, n_actions=len(seq), ideal_actions=IDEAL[task],
               max_progress=max(seq, default=1), progress_seq=" ".join(map(str, seq)),
               had_reversal=M.detect_reversal(seq), train_steps=0, annotated_actions=12)
    row.update(kw)
    return row


# Wilson 95 % intervals for n = 50 (z = 1.96), to 3 decimals: an independent table to check the implementation by.
WILSON_50 = {0: (0.000, 0.071), 5: (0.043, 0.214), 10: (0.112, 0.330), 25: (0.366, 0.634),
             40: (0.670, 0.888), 45: (0.786, 0.957), 48: (0.865, 0.989), 50: (0.929, 1.000)}


@pytest.mark.parametrize("k", sorted(WILSON_50))
def test_wilson_matches_reference_table(k: int) -> None:
    lo, hi = M.wilson_interval(k, 50)
    assert lo == pytest.approx(WILSON_50[k][0], abs=6e-4)
    assert hi == pytest.approx(WILSON_50[k][1], abs=6e-4)


@pytest.mark.parametrize("n", [6, 11, 21, 22])
@pytest.mark.parametrize("all_", [False, True])
def test_wilson_never_excludes_its_estimate_at_the_edges(n: int, all_: bool) -> None:
    # Unclamped, 6/6 and 21/21 gave an upper bound of 0.9999999999999999 and 0/11, 0/22 a lower
    # bound of ~2e-17: a hair outside the estimate, which crashed Figure 6's error bars.
    k = n if all_ else 0
    lo, hi = M.wilson_interval(k, n)
    assert lo <= k / n <= hi
    assert (hi == 1.0) if all_ else (lo == 0.0)


def test_wilson_rejects_bad_counts() -> None:
    with pytest.raises(ValueError, match="n > 0"):
        M.wilson_interval(0, 0)
    with pytest.raises(ValueError, match="k <= n"):
        M.wilson_interval(6, 5)


def test_success_rate() -> None:
    assert M.success_rate([True, False, True, True]) == 0.75
    with pytest.raises(ValueError):
        M.success_rate([])


def test_action_efficiency_counts_failed_short_trial_as_ideal() -> None:
    # stack, ideal 6: a success in 6, a success in 8, a failure after 3 actions (counts 6).
    assert M.action_efficiency([6, 8, 3], 6) == pytest.approx(18 / 20)
    # row, ideal 4: a success in 4 and a failure in 10.
    assert M.action_efficiency([4, 10], 4) == pytest.approx(8 / 14)
    # per-trial ideals (a row trial and a stack trial)
    assert M.action_efficiency([4, 12], [4, 6]) == pytest.approx(10 / 16)


def test_progress_mean_and_se_by_hand() -> None:
    mean, se = M.progress_mean_se([4, 3, 2, 4])
    f = [1.0, 0.75, 0.5, 1.0]
    m = sum(f) / 4
    sd = math.sqrt(sum((x - m) ** 2 for x in f) / 3)
    assert mean == pytest.approx(0.8125)
    assert se == pytest.approx(sd / 2)
    assert se == pytest.approx(0.1196784, abs=1e-6)
    one_mean, one_se = M.progress_mean_se([3])
    assert one_mean == 0.75 and math.isnan(one_se)
    with pytest.raises(ValueError):
        M.progress_mean_se([5])


def test_reversal_detection() -> None:
    assert M.detect_reversal([1, 2, 3, 2, 3, 4])
    assert not M.detect_reversal([1, 2, 2, 3, 4])
    assert not M.detect_reversal([])
    assert M.detect_reversal("2 3 2")
    assert not M.detect_reversal([1, 2], initial=1)
    assert M.detect_reversal([1, 2], initial=2)  # the first action undid progress
    assert M.parse_progress_seq("[1, 2, 3]") == (1, 2, 3)
    assert M.parse_progress_seq(np.array([2, 3])) == (2, 3)
    assert M.parse_progress_seq(float("nan")) == ()
    with pytest.raises(ValueError, match="not an integer"):
        M.parse_progress_seq("1 2.5")


def test_recovery() -> None:
    success = [True, False, True, False]
    reversed_ = [True, True, False, False]
    assert M.recovery(success, reversed_, "stack") == 0.5
    assert M.recovery(success, [False] * 4, "row") is None
    assert M.recovery(success, reversed_, "unstack") is None


def test_efficiency_ratios() -> None:
    assert M.compute_efficiency(0.36, 0) == pytest.approx(0.36)
    assert M.compute_efficiency(0.30, 40_000) == pytest.approx(0.30 / 40_001)
    assert M.sample_efficiency(0.36, 12) == pytest.approx(0.03)
    assert math.isnan(M.sample_efficiency(0.5, 0))
    with pytest.raises(ValueError):
        M.compute_efficiency(0.5, -1)


def test_mcnemar_hand_case() -> None:
    # 1 pair where only B succeeds, 6 where only A succeeds, 3 concordant pairs.
    a = [False] + [True] * 6 + [True, True, False]
    b = [True] + [False] * 6 + [True, True, False]
    b01, b10, p = M.mcnemar_exact(a, b)
    assert (b01, b10) == (1, 6)
    assert p == pytest.approx(2 * (1 + 7) / 2 ** 7)  # two-sided binomial(7, 0.5), X <= 1
    assert M.mcnemar_exact([True, False], [True, False]) == (0, 0, 1.0)
    with pytest.raises(ValueError):
        M.mcnemar_exact([True], [True, False])


def test_holm_by_hand() -> None:
    adj = M.holm([0.01, 0.04, 0.03, 0.005])
    assert adj == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert M.holm([0.9, 0.01]) == pytest.approx([0.9, 0.02])
    assert M.holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])  # monotone step-down


def _synthetic() -> pd.DataFrame:
    rows = [
        trial("ssr_ccd", "stack", [1, 2, 2, 3, 2, 3, 3, 4], True, 0),  # a recovery
        trial("ssr_ccd", "stack", [1, 2, 2, 3, 3, 3, 3, 3, 3, 3], False, 1),  # never reverses
        trial("ssr_ccd", "stack", [1, 2, 1, 1], False, 2),  # reversal, failed short (counts 6)
        trial("ssr_ccd", "stack", [1, 2, 2, 3, 3, 4], True, 3),
        trial("ssr_ccd", "row", [1, 2, 3, 3, 4], True, 0),  # ideal 4
        trial("ssr_ccd", "row", [1, 2], False, 1),
        trial("ssr_ccd", "unstack", [2, 1, 2, 3, 3, 4], True, 0),  # reversal, but unstack
        trial("ssr_ccd", "unstack", [2, 3], False, 1),
    ]
    return pd.DataFrame(rows)


def test_summarize_trials_by_hand() -> None:
    s = S.summarize_trials(_synthetic()).set_index("task")
    st = s.loc["stack"]
    assert (st.trials, st.successes, st.success_rate) == (4, 2, 0.5)
    assert st.action_efficiency == pytest.approx(24 / (8 + 10 + 6 + 6))
    assert st.progress == pytest.approx(0.8125)
    assert st.progress_se == pytest.approx(0.1196784, abs=1e-6)
    assert (st.reversal_trials, st.recovered, st.recovery) == (2, 1, 0.5)
    assert (st.success_ci_low, st.success_ci_high) == pytest.approx(M.wilson_interval(2, 4))
    assert (st.recovery_ci_low, st.recovery_ci_high) == pytest.approx(M.wilson_interval(1, 2))
    assert st.action_efficiency_ci_low <= st.action_efficiency <= st.action_efficiency_ci_high
    assert st.action_efficiency_ci_low < st.action_efficiency_ci_high  # 3 distinct trial terms
    assert st.seeds == 1 and st.seed_values == {"0": {
        "success_rate": 0.5, "action_efficiency": pytest.approx(24 / 30),
        "progress": 0.8125, "recovery": 0.5}}
    assert all(v is None for v in st.seed_sd.values())
    rw = s.loc["row"]
    assert rw.action_efficiency == pytest.approx(8 / (5 + 4))
    assert pd.isna(rw.recovery) and rw.reversal_trials == 0  # None -> NaN in a frame
    un = s.loc["unstack"]
    assert un.reversal_trials == 1 and pd.isna(un.recovery)


def test_average_over_tasks_by_hand() -> None:
    s = S.summarize_trials(_synthetic())
    avg = S.average_over_tasks(validate_trials(_synthetic()))
    assert avg["success_rate"] == pytest.approx((0.5 + 0.5 + 0.5) / 3)
    assert avg["progress_se"] == pytest.approx(math.sqrt((s["progress_se"] ** 2).sum()) / 3)
    assert avg["recovery"] == pytest.approx(0.5)  # only stack has a recovery value
    assert avg["trials"] == 8 and avg["tasks"] == 3
    assert avg["action_efficiency"] == pytest.approx(s["action_efficiency"].mean())
    assert (avg["success_ci_low"], avg["success_ci_high"]) == pytest.approx(
        M.wilson_interval(0.5 * 8, 8))
    assert avg["action_efficiency_ci_low"] <= avg["action_efficiency"] \
        <= avg["action_efficiency_ci_high"]
    eff = S.efficiency_columns(0.4, 0.8, 40_000, 12)
    assert eff["success_per_train_step"] == pytest.approx(0.4 / 40_001)
    assert eff["progress_per_annotated_action"] == pytest.approx(0.8 / 12)


def test_validation_derives_and_corrects_had_reversal() -> None:
    df = _synthetic().drop(columns="had_reversal")
    assert validate_trials(df)["had_reversal"].tolist() == [True, False, True, False,
                                                            False, False, True, False]
    df = _synthetic()
    df.loc[1, "had_reversal"] = True  # claims a reversal that progress_seq does not show
    with pytest.warns(AnalysisWarning, match="1 row"):
        out = validate_trials(df)
    assert out.loc[1, "had_reversal"] == False  # noqa: E712 (numpy bool)


@pytest.mark.parametrize("change, message", [
    (lambda d: d.drop(columns=["seed", "env"]), r"missing column\(s\) \['env', 'seed'\]"),
    (lambda d: d.assign(success="maybe"), "'success'.*booleans"),
    (lambda d: d.assign(max_progress=5), "'max_progress'.*1..4"),
    (lambda d: d.assign(n_actions=3), "length == n_actions"),
    (lambda d: d.assign(progress_seq="1 x"), "'progress_seq'"),
    (lambda d: pd.concat([d, d.iloc[:1]]), "share a trial key"),
    (lambda d: d.assign(max_progress=3, success=True).iloc[[1]], "4 on every successful"),
])
def test_validation_errors_name_the_problem(change, message) -> None:
    with pytest.raises(TrialDataError, match=message):
        validate_trials(change(_synthetic()))


# --- ratios of sums, the seed bootstrap, performance profiles --------------------------------
def _seed(k: int, n: int) -> M.Terms:
    """Success terms of one policy seed with k successes in n trials."""
    return np.r_[np.ones(k), np.zeros(n - k)], np.ones(n)


def test_metric_terms_by_hand() -> None:
    # stack: success in 6, success in 8 (reversed), failure after 3 actions (reversed).
    args = ("stack", [True, True, False], [6, 8, 3], [6, 6, 6], [4, 4, 2], [False, True, True])
    num, den = M.metric_terms("action_efficiency", *args)
    assert num.tolist() == [6, 6, 6] and den.tolist() == [6, 8, 6]
    assert M.ratio(num, den) == pytest.approx(18 / 20) == M.action_efficiency([6, 8, 3], 6)
    num, den = M.metric_terms("progress", *args)
    assert num.tolist() == [1.0, 1.0, 0.5] and M.ratio(num, den) == pytest.approx(2.5 / 3)
    num, den = M.metric_terms("recovery", *args)
    assert num.tolist() == [1.0, 0.0] and den.tolist() == [1.0, 1.0]  # the reversed trials only
    num, den = M.metric_cells("recovery", *args)  # every trial, the unreversed ones at (0, 0)
    assert num.tolist() == [0.0, 1.0, 0.0] and den.tolist() == [0.0, 1.0, 1.0]
    assert M.metric_terms("recovery", "unstack", *args[1:]) is None
    with pytest.raises(ValueError, match="unknown metric"):
        M.metric_terms("speed", *args)


def test_seed_estimate_is_the_mean_over_tasks_of_seed_means() -> None:
    strata = [[_seed(45, 50), _seed(5, 50)], [_seed(10, 20)]]
    assert M.seed_estimate(strata) == pytest.approx(((0.9 + 0.1) / 2 + 0.5) / 2)


def test_disagreeing_seeds_widen_the_interval_beyond_wilson() -> None:
    # Two training runs of one method on one task: 45/50 and 5/50. Pooled, 50/100 trials have a
    # Wilson interval of about [0.40, 0.60]; resampling the runs as well must show that a third
    # run could land anywhere between the two, so the interval is far wider.
    est, lo, hi, se = M.seed_bootstrap([[_seed(45, 50), _seed(5, 50)]])
    w_lo, w_hi = M.wilson_interval(50, 100)
    assert est == 0.5 and (w_lo, w_hi) == pytest.approx((0.404, 0.596), abs=1e-3)
    assert hi - lo > 3 * (w_hi - w_lo)
    assert lo < 0.2 and hi > 0.8 and se > 0.2
    # Two runs that agree trial by trial (the same 25 of the same 50 scenes) carry no more
    # information about the scenes than one: the interval is that of 25/50, not of 50/100.
    est, lo, hi, _ = M.seed_bootstrap([[_seed(25, 50), _seed(25, 50)]])
    one_lo, one_hi = M.wilson_interval(25, 50)
    assert est == 0.5 and 0.85 < (hi - lo) / (one_hi - one_lo) < 1.15


def test_seeds_share_scenes_so_copies_of_one_seed_do_not_narrow_the_interval() -> None:
    # 50 scenes, one seed at 25/50. The same outcomes copied as three seeds is one run's evidence
    # three times; resampling each copy's trials separately (the old two-level bootstrap) gave
    # [0.43, 0.58] against one seed's [0.36, 0.64]. The crossed draw gives one seed's width.
    one = M.seed_bootstrap([[_seed(25, 50)]])
    three = M.seed_bootstrap([[_seed(25, 50)] * 3])
    assert (three[2] - three[1]) == pytest.approx(one[2] - one[1], rel=0.12)
    # Scene difficulty shared by seeds that otherwise differ: scenes 0-19 are solved by every
    # seed, 20-39 by one of three, 40-49 by none. Shared hard scenes keep the interval as wide
    # as the scene sample says: at least the width of a single seed with the mean rate.
    seeds = []
    for s in range(3):
        ok = np.r_[np.ones(20), (np.arange(20) % 3 == s).astype(float), np.zeros(10)]
        seeds.append((ok, np.ones(50)))
    est, lo, hi, _ = M.seed_bootstrap([seeds])
    k = round(est * 50)
    assert est == pytest.approx((20 + 20 / 3) / 50, abs=0.01)
    w_lo, w_hi = M.wilson_interval(k, 50)
    assert hi - lo > 0.9 * (w_hi - w_lo)


def test_crossed_bootstrap_aligns_seeds_by_scene_and_skips_non_counting_trials() -> None:
    a, b = M.align_by_scene([([0, 2], (np.array([1.0, 0.0]), np.ones(2))),
                             ([1, 2], (np.array([1.0, 1.0]), np.ones(2)))])
    assert a[0].tolist() == [1, 0, 0] and a[1].tolist() == [1, 0, 1]  # scene 1 not run: (0, 0)
    assert b[0].tolist() == [0, 1, 1] and b[1].tolist() == [0, 1, 1]
    est, lo, hi, se = M.seed_bootstrap([[a, b]])
    assert est == pytest.approx((0.5 + 1.0) / 2) and lo <= est <= hi and se > 0
    with pytest.raises(ValueError, match="aligned by scene"):
        M.seed_bootstrap([[_seed(1, 2), _seed(1, 3)]])
    with pytest.raises(ValueError, match="twice"):
        M.align_by_scene([([0, 0], (np.ones(2), np.ones(2)))])
    # Recovery: 2 seeds, few reversed trials; replicates where a seed draws none still give an
    # interval inside [0, 1].
    r0 = (np.r_[1.0, np.zeros(19)], np.r_[1.0, 1.0, np.zeros(18)])
    r1 = (np.zeros(20), np.r_[0.0, 0.0, 1.0, np.zeros(17)])
    est, lo, hi, _ = M.seed_bootstrap([[r0, r1]])
    assert est == pytest.approx(0.25) and 0.0 <= lo <= est <= hi <= 1.0


def test_clustered_sign_test_is_mcnemar_for_one_seed_and_counts_scenes_otherwise() -> None:
    a = np.array([1, 1, 1, 1, 1, 1, 0, 0, 1, 0], bool)
    b = np.array([0, 0, 0, 0, 0, 1, 1, 0, 1, 0], bool)
    _, _, p = M.mcnemar_exact(a, b)
    assert M.clustered_sign_test(a.astype(int) - b.astype(int)) == pytest.approx(p, abs=1e-12)
    # By hand: scenes with d = 3, 1, -1 (e.g. three seeds). Sum 3; of the 8 sign patterns the
    # sums are +-5, +-3, +-3, +-1 (each pair), so P(|S| >= 3) = 6/8.
    assert M.clustered_sign_test([3, 1, -1]) == pytest.approx(6 / 8)
    # The same 6 A-only pairs as 6 scenes (p = 2/64) or as 2 scenes of 3 seeds (p = 2/4 = 0.5).
    assert M.clustered_sign_test([1] * 6) == pytest.approx(2 / 64)
    assert M.clustered_sign_test([3, 3]) == pytest.approx(0.5)
    assert M.clustered_sign_test([0, 0]) == 1.0
    with pytest.raises(ValueError, match="integers"):
        M.clustered_sign_test([0.5])


def test_seed_bootstrap_is_reproducible_and_contains_its_estimate() -> None:
    strata = [[_seed(30, 50), _seed(20, 50), _seed(40, 50)], [_seed(3, 50)]]
    a, b = M.seed_bootstrap(strata), M.seed_bootstrap(strata)
    assert a == b  # fixed resampling seed: tables are byte-reproducible
    assert a[1] <= a[0] <= a[2]


def test_one_seed_bootstrap_matches_a_binomial_interval() -> None:
    # One seed: BCa over trials. For 25/50 it agrees with Wilson to about 0.02.
    est, lo, hi, se = M.seed_bootstrap([[_seed(25, 50)]])
    w_lo, w_hi = M.wilson_interval(25, 50)
    assert est == 0.5 and lo == pytest.approx(w_lo, abs=0.03) and hi == pytest.approx(w_hi, abs=0.03)
    assert se == pytest.approx(math.sqrt(0.25 / 50), rel=0.15)
    # Nothing varies: a zero-width interval; nothing to resample (one trial): NaN bounds.
    assert M.seed_bootstrap([[_seed(50, 50)]])[:3] == (1.0, 1.0, 1.0)
    assert all(math.isnan(v) for v in M.seed_bootstrap([[_seed(1, 1)]])[1:])
    with pytest.raises(ValueError, match="denominator"):
        M.seed_bootstrap([[(np.ones(2), np.zeros(2))]])
    with pytest.raises(ValueError, match="denominator"):
        M.seed_bootstrap([[(np.ones(2), -np.ones(2))]])


def test_seed_sd_and_performance_profile_by_hand() -> None:
    assert M.seed_sd([0.9, 0.1]) == pytest.approx(math.sqrt(0.32))
    assert math.isnan(M.seed_sd([0.5])) and math.isnan(M.seed_sd([0.5, None]))
    prof = M.performance_profile([0.2, 0.5, 0.5, 1.0], [0.0, 0.2, 0.5, 0.9, 1.0])
    assert prof.tolist() == [1.0, 0.75, 0.25, 0.25, 0.0]  # strictly above each threshold
    with pytest.raises(ValueError):
        M.performance_profile([], [0.5])


def test_summary_with_two_disagreeing_seeds() -> None:
    rows = [trial("ssr_ccd", "stack", [1, 4] if t < 9 else [1, 2], t < 9, t, policy_seed=0)
            for t in range(10)]
    rows += [trial("ssr_ccd", "stack", [1, 4] if t < 1 else [1, 2], t < 1, t, policy_seed=1)
             for t in range(10)]
    cell = S.summarize_trials(pd.DataFrame(rows)).iloc[0]
    assert (cell.seeds, cell.trials, cell.successes, cell.success_rate) == (2, 20, 10, 0.5)
    assert cell.seed_values["0"]["success_rate"] == 0.9
    assert cell.seed_values["1"]["success_rate"] == 0.1
    assert cell.seed_sd["success_rate"] == pytest.approx(math.sqrt(0.32))
    w_lo, w_hi = M.wilson_interval(10, 20)
    assert cell.success_ci_high - cell.success_ci_low > w_hi - w_lo
    assert cell.progress_se > 0  # the bootstrap's standard error


def _imports(module: str) -> set[str]:
    tree = ast.parse((REPO / "analysis" / f"{module}.py").read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            out.add(node.module or "")
            if node.module == "analysis":
                out |= {f"analysis.{a.name}" for a in node.names}
    return out


def test_metrics_is_pure_and_below_loading() -> None:
    # metrics: numpy, scipy and the standard library only; loading builds on it, never the reverse.
    roots = {name.split(".")[0] for name in _imports("metrics")}
    assert roots <= {"__future__", "dataclasses", "math", "warnings", "typing", "numpy", "scipy"}, roots
    assert "analysis.metrics" in _imports("loading")
    assert not {"analysis.summary", "analysis.tables"} & _imports("loading")


def test_a_topple_earns_no_progress() -> None:
    # Unstack from a full tower (progress 1): one block off (2), then a topple reads as fully
    # unstacked (4). The table counts the progress before the topple; other end reasons keep
    # the maximum, and rows without end_reason are unchanged.
    rows = pd.DataFrame([trial("ssr_ccd", "unstack", [2, 2, 4], False, 0, end_reason="topple",
                               initial_progress=1),
                         trial("ssr_ccd", "unstack", [2], False, 1, end_reason="topple",
                               initial_progress=1),
                         trial("ssr_ccd", "unstack", [2, 3, 4], True, 2, end_reason="success",
                               initial_progress=1)])
    out = validate_trials(rows)
    assert out["max_progress"].tolist() == [2, 1, 4]
    assert validate_trials(out)["max_progress"].tolist() == [2, 1, 4]  # validated twice: the same
    # The project rule needs end_reason (the default, original rule does not: tests/test_protocol_original.py)
    assert validate_trials(rows.drop(columns=["end_reason"]), topple_scoring="project"
                           )["max_progress"].tolist() == [4, 2, 4]


# --- seeds drawn jointly across tasks (issue 21) ---------------------------------------------
def _tasks(rates_per_seed: list[list[int]], n: int = 50) -> list[list[M.Terms]]:
    """strata[t][s]: seed s solves rates_per_seed[s][t] of task t's n scenes."""
    return [[_seed(k[t], n) for k in rates_per_seed] for t in range(len(rates_per_seed[0]))]


def test_joint_seed_draw_widens_when_a_seed_is_good_on_every_task() -> None:
    # Four tasks, three training campaigns: seed 0 solves 45 of 50 scenes on every task, seed 1
    # 25, seed 2 5 (SSR's seed k shares its checkpoints across folds, so this is what shared
    # seeds look like). Drawing seeds per task averages four independent draws and shrinks the
    # seed spread by about half; one draw shared by the tasks keeps it.
    strata = _tasks([[45] * 4, [25] * 4, [5] * 4])
    joint = M.seed_bootstrap(strata)
    per_task = M.seed_bootstrap(strata, joint_seeds=False)
    assert joint[0] == per_task[0] == pytest.approx(0.5)
    assert joint[2] - joint[1] > 1.6 * (per_task[2] - per_task[1])
    assert joint[3] > 1.6 * per_task[3]
    # Seeds that trade off between tasks (each good on one task only) average out: the joint
    # draw is narrower, the per-task draw cannot see it.
    traded = _tasks([[45, 5, 25, 25], [5, 45, 25, 25], [25, 25, 45, 5]])
    assert (M.seed_bootstrap(traded)[2] - M.seed_bootstrap(traded)[1]
            < M.seed_bootstrap(traded, joint_seeds=False)[2]
            - M.seed_bootstrap(traded, joint_seeds=False)[1])


def test_joint_draw_matches_seeds_by_label_and_keeps_one_task_cells() -> None:
    strata = _tasks([[45, 40], [25, 20], [5, 10]])
    base = M.seed_bootstrap(strata)
    # Task 1 lists its seeds in another order: the labels put seed k of both tasks together.
    shuffled = [strata[0], [strata[1][2], strata[1][0], strata[1][1]]]
    again = M.seed_bootstrap(shuffled, seed_labels=[[0, 1, 2], [2, 0, 1]])
    assert again == pytest.approx(base, abs=1e-12)
    assert M.seed_bootstrap(shuffled) != pytest.approx(base, abs=1e-6)  # by position: other pairs
    # A task without seed 2 (e.g. recovery undefined there): still an interval around the estimate.
    est, lo, hi, _ = M.seed_bootstrap([strata[0], strata[1][:2]], seed_labels=[[0, 1, 2], [0, 1]])
    assert lo <= est <= hi
    # One task: the joint and the per-task draw are the same draw (Table 2's cells unchanged).
    assert M.seed_bootstrap([strata[0]]) == M.seed_bootstrap([strata[0]], joint_seeds=False)
    with pytest.raises(ValueError, match="seed_labels"):
        M.seed_bootstrap(strata, seed_labels=[[0, 1, 2], [0, 0, 1]])
    with pytest.raises(ValueError, match="seed_labels"):
        M.seed_bootstrap(strata, seed_labels=[[0, 1, 2]])


def test_table4_average_draws_seeds_jointly() -> None:
    # The same hand-built table through the summaries: a seed good on both tasks at once.
    rows = []
    for task in ("stack", "row"):
        for s, k in ((0, 18), (1, 10), (2, 2)):
            rows += [trial("ssr_ccd", task, [1, 2, 3, 4] if t < k else [1, 2, 1, 2], t < k, t,
                           policy_seed=s) for t in range(20)]
    avg = S.average_over_tasks(validate_trials(pd.DataFrame(rows)))
    cell = {t: {s: {"success": [i < k for i in range(20)], "trial": list(range(20))}
                for s, k in ((0, 18), (1, 10), (2, 2))} for t in ("stack", "row")}
    strata, labels = M.SUCCESS.labelled_strata(cell)
    assert labels == [[0, 1, 2], [0, 1, 2]]
    assert (avg["success_ci_low"], avg["success_ci_high"]) == pytest.approx(
        M.seed_bootstrap(strata)[1:3])
    narrow = M.seed_bootstrap(strata, joint_seeds=False)
    assert avg["success_ci_high"] - avg["success_ci_low"] > 1.2 * (narrow[2] - narrow[1])


def test_paired_difference_interval_inverts_exact_mcnemar() -> None:
    from scipy.stats import binomtest
    # results/switches: default 128 -> uniform release 115 of 200, 26 switched-only, 39 default-only.
    d, lo, hi = M.paired_difference_interval(26, 39, 200)
    ci = binomtest(26, 65).proportion_ci(0.95, method="exact")
    assert d == pytest.approx(-0.065)
    assert (lo, hi) == pytest.approx((65 / 200 * (2 * ci.low - 1), 65 / 200 * (2 * ci.high - 1)))
    assert lo < 0 < hi and M.mcnemar_exact([True] * 39 + [False] * 26,
                                           [False] * 39 + [True] * 26)[2] > 0.05
    # It excludes 0 exactly when the exact McNemar p is below 0.05.
    for b01, b10 in ((10, 30), (23, 49), (14, 26), (15, 28), (0, 6), (6, 0)):
        _, lo, hi = M.paired_difference_interval(b01, b10, 200)
        p = float(binomtest(b01, b01 + b10, 0.5).pvalue)
        assert (lo > 0 or hi < 0) == (p < 0.05), (b01, b10, p, lo, hi)
    assert M.paired_difference_interval(0, 0, 200) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="paired counts"):
        M.paired_difference_interval(150, 60, 200)
