"""The paired-test family of analysis/tables.py on hand-built trials: the project's pairs, a new
method against each baseline present, --compare choosing the pairs, Holm over the family tested,
the one-line errors; and the paper's orderings in the tidy CSV."""
from __future__ import annotations

import json
import warnings
from io import StringIO

import pandas as pd
import pytest

from analysis import loading, metrics, tables
from test_metrics import trial
from test_tables import run_main, seeded_rows, write_index

# Successes on the same 8 scenes of stack: mine solves 0-6, ssr_ccd 0-3, ssr_l2cd 0-1, transporter
# 0, oracle all (built in, not a baseline: never paired by default).
WINS = {"mine": 7, "ssr_ccd": 4, "ssr_l2cd": 2, "transporter": 1, "oracle": 8}


def rows(methods=tuple(WINS), **kw) -> list[dict]:
    return [trial(m, "stack", [1, 2, 3, 4] if t < WINS[m] else [1, 2, 1, 2], t < WINS[m], t, **kw)
            for m in methods for t in range(8)]


def pairs(cmp: pd.DataFrame) -> list[tuple[str, str]]:
    return list(dict.fromkeys(zip(cmp["method_a"], cmp["method_b"])))


def test_only_built_in_methods_keep_the_project_family() -> None:
    present = {"ssr_ccd", "ssr_l2cd", "transporter", "ssr_ccd_ft", "ssr_l2cd_ft", "spot_q", "oracle",
               "random"}
    assert tables.comparison_family(present) == list(tables.COMPARISONS)
    assert tables.comparison_family({"ssr_ccd", "transporter", "spot_q"}) == [("ssr_ccd", "transporter")]
    assert tables.BUILTIN_METHODS >= set(tables.METHOD_ORDER)


def test_a_new_method_is_paired_with_each_baseline_present() -> None:
    # oracle is built in but not a baseline; spot_q (a baseline) has no trials: no pair with either.
    got = tables.comparison_family({"ssr_ccd", "ssr_l2cd", "transporter", "oracle", "mine", "alt"})
    assert got == [("ssr_ccd", "ssr_l2cd"), ("ssr_ccd", "transporter"),
                   ("alt", "ssr_ccd"), ("alt", "ssr_l2cd"), ("alt", "transporter"),
                   ("mine", "ssr_ccd"), ("mine", "ssr_l2cd"), ("mine", "transporter")]
    cmp = tables.paired_comparisons(pd.DataFrame(rows()))
    assert pairs(cmp) == [("ssr_ccd", "ssr_l2cd"), ("ssr_ccd", "transporter"), ("mine", "ssr_ccd"),
                          ("mine", "ssr_l2cd"), ("mine", "transporter")]
    assert len(cmp) == 10  # 5 pairs x (stack + pooled)
    vs = cmp[(cmp.method_a == "mine") & (cmp.method_b == "ssr_l2cd") & (cmp.task == "stack")].iloc[0]
    assert (vs.pairs, vs.success_a, vs.success_b, vs.b10, vs.b01) == (8, 7, 2, 5, 0)
    assert vs.p == pytest.approx(metrics.mcnemar_exact([t < 7 for t in range(8)],
                                                       [t < 2 for t in range(8)])[2]) == 2 / 32
    assert cmp["p_holm"].tolist() == pytest.approx(metrics.holm(cmp["p"].to_numpy()).tolist())
    # Without the new method the project's pairs are tested alone, and Holm over them only.
    alone = tables.paired_comparisons(pd.DataFrame(rows(["ssr_ccd", "ssr_l2cd", "transporter"])))
    assert pairs(alone) == list(tables.COMPARISONS[:2])
    assert alone["p_holm"].tolist() == pytest.approx(metrics.holm(alone["p"].to_numpy()).tolist())


def test_compare_picks_exactly_those_pairs_with_holm_over_them(tmp_path, capsys) -> None:
    write_index(tmp_path / "runs", rows())
    args = [str(tmp_path / "runs"), "--format", "json"]
    rc, out, _ = run_main(args, capsys)
    default = pd.DataFrame(json.loads(out)["comparisons"])
    rc, out, _ = run_main(args + ["--compare", "mine,transporter", "--compare", " ssr_l2cd , ssr_ccd",
                                  "--compare", "mine,transporter"], capsys)
    assert rc == 0
    cmp = pd.DataFrame(json.loads(out)["comparisons"])
    assert pairs(cmp) == [("mine", "transporter"), ("ssr_l2cd", "ssr_ccd")] and len(cmp) == 4
    assert cmp["p_holm"].tolist() == pytest.approx(metrics.holm(cmp["p"].to_numpy()).tolist())
    key = ["method_a", "method_b", "task"]
    both = cmp.merge(default, on=key, suffixes=("", "_default"))
    assert len(both) == 2  # mine vs transporter: the same test, a smaller family
    assert both["p"].tolist() == pytest.approx(both["p_default"].tolist())
    assert (both["p_holm"] <= both["p_holm_default"]).all()
    swapped = cmp[(cmp.method_a == "ssr_l2cd") & (cmp.task == "stack")].iloc[0]
    assert (swapped.b10, swapped.b01) == (0, 2)  # the order given: A = ssr_l2cd


@pytest.mark.parametrize("spec, says", [
    ("mine,nosuch", "nosuch is an unknown method"),
    ("spot_q,ssr_ccd", "spot_q has no trials"),
    ("ssr_ccd", "give two different methods as A,B"),
    ("ssr_ccd,ssr_ccd", "give two different methods as A,B"),
])
def test_compare_names_without_trials_are_one_line_errors(tmp_path, capsys, spec, says) -> None:
    write_index(tmp_path / "runs", rows())
    rc, out, err = run_main([str(tmp_path / "runs"), "--compare", spec], capsys)
    assert rc == 2 and out == "" and err.count("\n") == 1, err
    assert says in err and "methods with trials: transporter, ssr_l2cd, ssr_ccd, oracle, mine" in err


def test_a_method_fed_in_without_a_profile_is_said_to_have_no_partner(tmp_path) -> None:
    # runs/ carry the profile; a --trials CSV without one reads as "unknown": nothing pairs.
    df = pd.DataFrame(rows(["ssr_ccd"], profile="cpu") + rows(["mine"]))
    with pytest.warns(loading.AnalysisWarning, match=r"mine vs ssr_ccd: no trials share .*"
                      r"profiles \['unknown'\] vs \['cpu'\]"):
        assert tables.paired_comparisons(df).empty
    with warnings.catch_warnings():
        warnings.simplefilter("error", loading.AnalysisWarning)
        assert len(tables.paired_comparisons(pd.DataFrame(rows(["ssr_ccd", "mine"])))) == 2


def test_orderings_are_rows_of_the_tidy_csv(tmp_path, capsys) -> None:
    # As in test_tables.test_paper_orderings_are_checked_per_seed: row, ssr_ccd vs transporter,
    # seed 0 3 vs 1 of 4 (holds), seed 1 1 vs 2 (fails); holds on the mean, not on every seed.
    trials = (seeded_rows({0: [1, 1, 1, 0], 1: [1, 0, 0, 0]}, "ssr_ccd", "row")
              + seeded_rows({0: [1, 0, 0, 0], 1: [1, 1, 0, 0]}, "transporter", "row"))
    write_index(tmp_path / "runs", [dict(r, success=bool(r["success"])) for r in trials])
    rc, out, _ = run_main([str(tmp_path / "runs"), "--format", "csv"], capsys)
    assert rc == 0
    df = pd.read_csv(StringIO(out))
    o = df[df.table == "orderings"]
    assert set(o.method) == {"ssr_ccd > transporter"} and set(o.fold) == {"row"}
    assert set(o.env) == {"sim"} and set(o.profile) == {"unknown"}
    overall = o[o.policy_seed.isna()].set_index("metric")["value"].to_dict()
    assert overall == {"seeds": 2, "holds_every_seed": 0, "holds_on_mean": 1, "paper_a": 0.30,
                       "paper_b": 0.02}
    per_seed = o[o.policy_seed.notna()].pivot(index="policy_seed", columns="metric", values="value")
    assert per_seed.to_dict("index") == {0: dict(successes_a=3, successes_b=1, trials=4, holds=1),
                                         1: dict(successes_a=1, successes_b=2, trials=4, holds=0)}
    rc, js, _ = run_main([str(tmp_path / "runs"), "--format", "json"], capsys)
    (row,) = json.loads(js)["orderings"]
    assert row["successes_a"] == [3, 1] and row["holds"] == [True, False]


def test_table4_of_fewer_than_four_folds_says_it_cannot_be_compared():
    import json

    import pandas as pd

    from analysis.tables import coverage_warning
    from conftest import REPO

    rows = pd.DataFrame([json.loads(x) for x in (REPO / "results" / "cpu" / "index.jsonl").read_text().splitlines()])
    assert coverage_warning(rows) is None
    note = coverage_warning(rows[rows["fold"].isin(["row", "stack"])])
    assert "Table 4 averages fewer than 4 tasks for oracle (2)" in note and "cannot be compared" in note
