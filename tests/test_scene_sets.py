"""Scene sets (issue 21): the test scenes (trials 0-49) and the replication scenes (50-99) shown
each on their own and pooled, from a hand-built index where an ordering holds on one set only;
one set alone gives the tables exactly as before."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis import loading, metrics, orderings, render, scene_sets, tables
from conftest import REPO
from test_metrics import trial

TEST, REPL = 0, 50  # the first trial of each set


def rows(method: str, task: str, outcomes: dict[int, list[int]], first: int) -> list[dict]:
    """One method's trials of ``task``: outcomes[seed][i] is trial first + i's success."""
    return [trial(method, task, [1, 2, 3, 4] if ok else [1, 2, 1, 2], bool(ok), first + i, policy_seed=s)
            for s, oks in outcomes.items() for i, ok in enumerate(oks)]


def both_sets() -> list[dict]:
    """Four scenes per set. Stack: SSR-CCD beats SSR-L2CD on every seed of the test scenes
    (3 vs 1, 2 vs 1 of 4) and loses on every seed of the replication scenes (1 vs 2, 0 vs 1).
    Row: it wins on both sets (2 vs 1, 2 vs 0 on each)."""
    out = (rows("ssr_ccd", "stack", {0: [1, 1, 1, 0], 1: [1, 1, 0, 0]}, TEST)
           + rows("ssr_l2cd", "stack", {0: [1, 0, 0, 0], 1: [1, 0, 0, 0]}, TEST)
           + rows("ssr_ccd", "stack", {0: [1, 0, 0, 0], 1: [0, 0, 0, 0]}, REPL)
           + rows("ssr_l2cd", "stack", {0: [1, 1, 0, 0], 1: [1, 0, 0, 0]}, REPL))
    for first in (TEST, REPL):
        out += (rows("ssr_ccd", "row", {0: [1, 1, 0, 0], 1: [1, 1, 0, 0]}, first)
                + rows("ssr_l2cd", "row", {0: [1, 0, 0, 0], 1: [0, 0, 0, 0]}, first))
    return out


@pytest.fixture(scope="module")
def built() -> dict[str, pd.DataFrame]:
    return tables.build_by_scenes(pd.DataFrame(both_sets()))


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval, written out here to check the implementation by."""
    p = k / n
    centre, half = p + z * z / (2 * n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (centre - half) / (1 + z * z / n), (centre + half) / (1 + z * z / n)


def test_scene_set_of_a_trial_index() -> None:
    assert [loading.scene_set(t) for t in (0, 49, 50, 99, 100, 999)] == [
        "test", "test", "replication", "replication", "other", "other"]
    assert loading.describe_scene_set("replication") == "trials 50-99"
    assert loading.describe_scene_set("other") == "trials outside 0-49, 50-99"
    with pytest.raises(ValueError, match="unknown scene set 'tset'"):
        loading.in_scene_set(pd.DataFrame(both_sets()), "tset")


def test_each_set_and_pooled_against_hand_computed_values(built) -> None:
    t2 = built["table2"].set_index(["method", "task", "scenes"])
    # per seed: mean of each seed's rate; pooled: the 8 scenes of both sets per seed
    expected = {("ssr_ccd", "stack"): (5 / 8, 1 / 8, 6 / 16), ("ssr_l2cd", "stack"): (2 / 8, 3 / 8, 5 / 16),
                ("ssr_ccd", "row"): (4 / 8, 4 / 8, 8 / 16), ("ssr_l2cd", "row"): (1 / 8, 1 / 8, 2 / 16)}
    for (m, task), values in expected.items():
        for scenes, value in zip(("test", "replication", "pooled"), values):
            cell = t2.loc[(m, task, scenes)]
            assert cell.success_rate == pytest.approx(value), (m, task, scenes)
            assert cell.trials == (16 if scenes == "pooled" else 8)
    t4 = built["table4"].set_index(["method", "scenes"])
    assert t4.loc[("ssr_ccd", "test")].success_rate == pytest.approx((5 / 8 + 4 / 8) / 2)
    assert t4.loc[("ssr_ccd", "replication")].success_rate == pytest.approx((1 / 8 + 4 / 8) / 2)
    assert t4.loc[("ssr_ccd", "pooled")].success_rate == pytest.approx((6 / 16 + 8 / 16) / 2)
    assert list(built["table4"]["scenes"][:3]) == ["test", "replication", "pooled"]  # side by side
    sets = built["scene_sets"].set_index("scenes")
    assert sets.loc["pooled"].scenes_per_task == 8 and sets.loc["test"].trials == 32
    assert (sets.loc["replication"].first_trial, sets.loc["replication"].last_trial) == (50, 99)


def test_paired_tests_stay_inside_a_set(built) -> None:
    cmp = built["comparisons"].set_index(["task", "scenes"])
    # stack, test: scene 1 is won on both seeds, scene 2 on seed 0: scene sums (2, 1), p = 2/4
    assert tuple(cmp.loc[("stack", "test"), ["pairs", "b10", "b01"]]) == (8, 3, 0)
    assert cmp.loc[("stack", "test")].p == pytest.approx(0.5)
    assert tuple(cmp.loc[("stack", "replication"), ["b10", "b01"]]) == (0, 2)
    assert cmp.loc[("stack", "replication")].p == pytest.approx(0.5)
    # pooled: scene sums (2, 1, -1, -1) never add to 0 under sign flips, so p = 1
    assert tuple(cmp.loc[("stack", "pooled"), ["pairs", "b10", "b01"]]) == (16, 3, 2)
    assert cmp.loc[("stack", "pooled")].p == pytest.approx(1.0)
    # Holm within each set: two rows (stack, all) of p 0.5 in the test set
    assert cmp.loc[("stack", "test")].p_holm == pytest.approx(1.0)


def test_an_ordering_that_holds_on_one_set_only(built) -> None:
    order = built["orderings"].set_index(["task", "scenes"])
    assert order.loc[("stack", "test")].successes_a == [3, 2]
    assert order.loc[("stack", "replication")].holds == [False, False]
    pooled = order.loc[("stack", "pooled")]  # 4 vs 3 and 2 vs 2 of 8: the mean holds, seed 1 ties
    assert (pooled.successes_a, pooled.successes_b, pooled.trials) == ([4, 2], [3, 2], [8, 8])
    assert pooled.holds_on_mean and not pooled.holds_every_seed
    across = built[scene_sets.ACROSS].set_index("task")
    assert across.loc["stack"].holds_on_mean == {"test": True, "replication": False, "pooled": True}
    assert (across.loc["stack"].on_mean, across.loc["stack"].on_every_seed) == ("only on test",) * 2
    assert across.loc["row"].on_mean == "holds on both sets"


def test_pooled_intervals_resample_all_scenes_as_one_set(built) -> None:
    """The crossed bootstrap of the pooled rows is that of 8 scenes per task: the same as the
    rows renumbered into one set, and as the bootstrap of the hand-aligned scenes."""
    one_set = [dict(r, trial=r["trial"] - REPL + 4) if r["trial"] >= REPL else r for r in both_sets()]
    ref = tables.build_table4(pd.DataFrame(one_set)).set_index("method")
    got = built["table4"][built["table4"]["scenes"] == "pooled"].set_index("method")
    for c in ("success_rate", "success_ci_low", "success_ci_high", "progress_se"):
        assert got.loc["ssr_ccd", c] == pytest.approx(ref.loc["ssr_ccd", c], abs=1e-12), c
    ccd = {"stack": {0: [1, 1, 1, 0, 1, 0, 0, 0], 1: [1, 1, 0, 0, 0, 0, 0, 0]},
           "row": {0: [1, 1, 0, 0] * 2, 1: [1, 1, 0, 0] * 2}}
    strata = [[(np.array(v, float), np.ones(8)) for v in seeds.values()] for seeds in ccd.values()]
    _, low, high, _ = metrics.seed_bootstrap(strata, seed_labels=[[0, 1], [0, 1]])
    assert (got.loc["ssr_ccd", "success_ci_low"], got.loc["ssr_ccd", "success_ci_high"]) == (low, high)


def test_one_seed_cells_get_the_wilson_interval_of_each_set() -> None:
    df = pd.DataFrame(rows("spot_q", "stack", {0: [1, 1, 0, 0]}, TEST)
                      + rows("spot_q", "stack", {0: [1, 1, 1, 1]}, REPL))
    t2 = tables.build_by_scenes(df)["table2"].set_index("scenes")
    for scenes, k, n in (("test", 2, 4), ("replication", 4, 4), ("pooled", 6, 8)):
        assert (t2.loc[scenes].success_ci_low, t2.loc[scenes].success_ci_high) == pytest.approx(wilson(k, n))


def test_scene_verdicts() -> None:
    two = ["test", "replication"]
    assert orderings.scene_verdict({"test": True, "replication": True}, two) == "holds on both sets"
    assert orderings.scene_verdict({"test": False, "replication": True}, two) == "only on replication"
    assert orderings.scene_verdict({"test": False, "replication": False}, two) == "holds on neither set"
    assert orderings.scene_verdict({"test": True, "replication": None}, two) == \
        "holds on test; not compared on replication"
    three = [*two, "other"]
    assert orderings.scene_verdict(dict.fromkeys(three, True), three) == "holds on all 3 sets"
    assert orderings.scene_verdict({"test": True, "replication": True, "other": False}, three) == \
        "only on test and replication"


def test_markdown_json_and_csv_with_both_sets(tmp_path: Path, capsys) -> None:
    src = tmp_path / "t.csv"
    pd.DataFrame(both_sets()).to_csv(src, index=False)
    assert tables.main(["--trials", str(src), "--out", str(tmp_path / "md")]) == 0
    md = capsys.readouterr().out
    assert "> scene sets: test = trials 0-49 (4 scenes per task), replication = trials 50-99" in md
    assert "| Ordering           | Task   | Profile   | test               | replication  " in md
    assert "| ssr_ccd > ssr_l2cd | stack  | unknown   | holds (every seed) | fails              " \
           "| holds (seed mean)  | only on test       | only on test       |" in md
    t4 = (tmp_path / "md" / "table4.md").read_text().splitlines()
    assert t4[0].startswith("| Method   | Env   | Profile   | Scenes      | N Tasks")
    assert [line.split("|")[4].strip() for line in t4[2:5]] == ["test", "replication", "pooled"]
    assert "only on test" in (tmp_path / "md" / "orderings.md").read_text()
    assert not (tmp_path / "md" / f"{scene_sets.ACROSS}.md").exists()

    assert tables.main(["--trials", str(src), "--format", "json", "--out", str(tmp_path / "js")]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert list(doc) == ["profiles", "scene_sets", "warnings", "table2", "table4", "table5",
                         "comparisons", "orderings", scene_sets.ACROSS]
    assert [s["scenes"] for s in doc["scene_sets"]] == ["test", "replication", "pooled"]
    assert {r["scenes"] for r in doc["table2"]} == {"test", "replication", "pooled"}
    assert json.loads((tmp_path / "js" / f"{scene_sets.ACROSS}.json").read_text()) == doc[scene_sets.ACROSS]

    assert tables.main(["--trials", str(src), "--format", "csv"]) == 0
    long = pd.read_csv(pd.io.common.StringIO(capsys.readouterr().out))
    assert list(long.columns[:6]) == ["table", "method", "fold", "env", "profile", "scenes"]
    rate = long[(long.table == "table4") & (long.method == "ssr_ccd") & (long.metric == "success_rate")
                & long.policy_seed.isna()].set_index("scenes")["value"]
    assert rate.to_dict() == pytest.approx({"test": 9 / 16, "replication": 5 / 16, "pooled": 14 / 32})


def test_latex_and_scenes_option(tmp_path: Path, capsys) -> None:
    src = tmp_path / "t.csv"
    pd.DataFrame(both_sets()).to_csv(src, index=False)
    assert tables.main(["--trials", str(src), "--format", "latex"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "add --scenes test, replication or pooled" in err
    assert tables.main(["--trials", str(src), "--scenes", "other"]) == 2
    assert "--scenes other: these runs have no trial in it" in capsys.readouterr().err
    only = tmp_path / "repl.csv"
    pd.DataFrame([r for r in both_sets() if r["trial"] >= REPL]).to_csv(only, index=False)
    for fmt in ("markdown", "latex"):
        assert tables.main(["--trials", str(src), "--scenes", "replication", "--format", fmt]) == 0
        picked = capsys.readouterr().out
        assert tables.main(["--trials", str(only), "--format", fmt]) == 0
        assert picked == capsys.readouterr().out


@pytest.mark.parametrize("first", [TEST, REPL])
def test_one_set_gives_the_tables_as_before(first: int, tmp_path: Path, capsys) -> None:
    """One scene set (either): build_all's tables and render's document, nothing added."""
    df = pd.DataFrame([r for r in both_sets() if (r["trial"] >= REPL) == (first == REPL)])
    mine, before = tables.build_by_scenes(df), tables.build_all(df)
    assert list(mine) == list(before)
    for name in before:
        pd.testing.assert_frame_equal(mine[name], before[name])
    src = tmp_path / "t.csv"
    df.to_csv(src, index=False)
    for fmt in ("markdown", "json", "csv"):
        assert tables.main(["--trials", str(src), "--format", fmt]) == 0
        notes = [tables.coverage_warning(loading.validate_trials(df))]
        assert capsys.readouterr().out == render.document(before, fmt, notes)


@pytest.mark.slow
def test_committed_cpu_tables_rebuild_byte_for_byte(tmp_path: Path, capsys) -> None:
    """results/cpu holds the test scenes only: tables.md and tables.json are what they were."""
    cpu = REPO / "results" / "cpu"
    for fmt, ext in (("json", "json"), ("markdown", "md")):
        assert tables.main([str(cpu), "--format", fmt, "--out", str(tmp_path / ext), "--waterfall",
                            "none"]) == 0
        capsys.readouterr()
        for name in ("tables", "table2", "table4", "orderings"):
            assert (tmp_path / ext / f"{name}.{ext}").read_bytes() == (cpu / f"{name}.{ext}").read_bytes()


def test_a_replication_sweep_beside_the_committed_index(tmp_path: Path, capsys) -> None:
    """results/cpu (test scenes) and a later sweep's folder (replication scenes) read together."""
    for name, part in (("test", lambda t: t < REPL), ("repl", lambda t: t >= REPL)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "index.jsonl").write_text(
            "".join(json.dumps(r) + "\n" for r in both_sets() if part(r["trial"])))
    assert tables.main([str(tmp_path / "test"), str(tmp_path / "repl"), "--format", "json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [s["trials"] for s in doc["scene_sets"]] == [32, 32, 64]
    assert [r["on_mean"] for r in doc[scene_sets.ACROSS]] == ["only on test", "holds on both sets"]
