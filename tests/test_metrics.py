"""Metrics against hand-computed values (analysis/metrics.py); row validation (analysis/io.py)."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from analysis import metrics as M
from analysis.io import AnalysisWarning, TrialDataError, validate_trials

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


# Peers' Wilson 95 % table for n = 50 (shared/reference/peers.md §4), to 3 decimals.
WILSON_50 = {0: (0.000, 0.071), 5: (0.043, 0.214), 10: (0.112, 0.330), 25: (0.366, 0.634),
             40: (0.670, 0.888), 45: (0.786, 0.957), 48: (0.865, 0.989), 50: (0.929, 1.000)}


@pytest.mark.parametrize("k", sorted(WILSON_50))
def test_wilson_matches_reference_table(k: int) -> None:
    lo, hi = M.wilson_interval(k, 50)
    assert lo == pytest.approx(WILSON_50[k][0], abs=6e-4)
    assert hi == pytest.approx(WILSON_50[k][1], abs=6e-4)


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
    s = M.summarize_trials(_synthetic()).set_index("task")
    st = s.loc["stack"]
    assert (st.trials, st.successes, st.success_rate) == (4, 2, 0.5)
    assert st.action_efficiency == pytest.approx(24 / (8 + 10 + 6 + 6))
    assert st.progress == pytest.approx(0.8125)
    assert st.progress_se == pytest.approx(0.1196784, abs=1e-6)
    assert (st.reversal_trials, st.recovered, st.recovery) == (2, 1, 0.5)
    assert (st.success_ci_low, st.success_ci_high) == pytest.approx(M.wilson_interval(2, 4))
    rw = s.loc["row"]
    assert rw.action_efficiency == pytest.approx(8 / (5 + 4))
    assert pd.isna(rw.recovery) and rw.reversal_trials == 0  # None -> NaN in a frame
    un = s.loc["unstack"]
    assert un.reversal_trials == 1 and pd.isna(un.recovery)


def test_average_over_tasks_by_hand() -> None:
    s = M.summarize_trials(_synthetic())
    avg = M.average_over_tasks(s)
    assert avg["success_rate"] == pytest.approx((0.5 + 0.5 + 0.5) / 3)
    assert avg["progress_se"] == pytest.approx(math.sqrt((s["progress_se"] ** 2).sum()) / 3)
    assert avg["recovery"] == pytest.approx(0.5)  # only stack has a recovery value
    assert avg["trials"] == 8 and avg["tasks"] == 3
    eff = M.efficiency_columns(0.4, 0.8, 40_000, 12)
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
