"""Tables 2, 4, 5 from synthetic trial records: loading (both sweep layouts, policy seeds), JSON
shape, the tidy CSV, LaTeX that compiles, escaping, bad input, warnings, Figure 6, speed."""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
import types
import warnings
from io import StringIO
from pathlib import Path

import matplotlib.colors as mcolors
import numpy as np
import pandas as pd
import pytest

from analysis import figure, loading, metrics, paper, render, summary, tables
from conftest import REPO, run_cli  # tests/ is on sys.path (rootdir import mode)
from test_metrics import trial


def others(warnings) -> list[str]:
    """The warnings other than Table 4's note on fewer than four tasks, which the small fixtures
    (two tasks) always get (tests/test_analysis_comparisons.py tests that note)."""
    return [w for w in warnings if "Table 4 averages fewer than" not in w]

def write_index(root: Path, rows: list[dict]) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    path = root / "index.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def sim_rows() -> list[dict]:
    """ssr_ccd and ssr_l2cd on stack and unstack (3 trials each), lists as progress_seq."""
    rows = []
    for m, outcomes in (("ssr_ccd", (True, True, False)), ("ssr_l2cd", (False, True, False))):
        for task in ("stack", "unstack"):
            for t, ok in enumerate(outcomes):
                seq = [1, 2, 3, 4, 4, 4] if ok else [1, 2, 1, 2, 2, 2, 2]
                r = trial(m, task, seq, ok, t)
                r["progress_seq"] = seq
                rows.append(r)
    return rows


def run_main(args: list[str], capsys) -> tuple[int, str, str]:
    rc = tables.main(args)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_json_from_index_and_csv(tmp_path: Path, capsys) -> None:
    runs = tmp_path / "runs"
    write_index(runs, sim_rows())
    csv = tmp_path / "robot.csv"
    real = [trial("ssr_ccd", "row", [1, 2, 3, 4], True, t, env="real") for t in range(2)]
    real.append(trial("ssr_ccd", "stack", [1, 2, 3], False, 0, env="real"))  # a single trial
    pd.DataFrame(real).drop(columns="had_reversal").to_csv(csv, index=False)
    rc, out, _ = run_main([str(runs), "--trials", str(csv), "--format", "json",
                           "--out", str(tmp_path / "out")], capsys)
    assert rc == 0
    doc = json.loads(out)
    assert set(doc) == {"profiles", "warnings", "table2", "table4", "table5", "comparisons", "orderings"}
    assert doc["profiles"] == ["unknown"] and others(doc["warnings"]) == []
    assert {(c["method_b"], c["task"]) for c in doc["comparisons"]} == {
        ("ssr_l2cd", "stack"), ("ssr_l2cd", "unstack"), ("ssr_l2cd", "all")}
    base = {"method", "env", "trials", "success_rate", "success_ci_low", "success_ci_high",
            "action_efficiency", "progress", "progress_se", "recovery", "train_steps",
            "annotated_actions"}
    for name, keys in (("table2", paper.TABLE2_KEYS), ("table4", paper.TABLE4_KEYS),
                       ("table5", paper.TABLE5_KEYS)):
        for row in doc[name]:
            assert base <= set(row), name
            assert {f"paper_{k}" for k in keys} <= set(row), name
            assert ("task" in row) == (name != "table4")
    t4 = {r["method"] for r in doc["table4"] if r["env"] == "sim"}
    assert t4 == {"ssr_ccd", "ssr_l2cd"}
    assert all(set(paper.EFFICIENCY_KEYS) <= set(r) for r in doc["table4"])
    t2 = {(r["method"], r["task"], r["env"]): r for r in doc["table2"]}
    unstack = t2[("ssr_ccd", "unstack", "sim")]
    assert unstack["recovery"] is None and unstack["paper_recovery"] is None
    assert unstack["paper_success_rate"] == 0.66
    assert unstack["diff_success_rate"] == pytest.approx(2 / 3 - 0.66)
    assert unstack["paper_action_efficiency"] is None  # not in the text of Sec. C.3
    assert t2[("ssr_ccd", "stack", "real")]["progress_se"] is None  # n = 1: NaN -> null
    assert t2[("ssr_ccd", "stack", "real")]["paper_success_rate"] is None  # Table 2 is sim only
    t5 = {r["task"]: r for r in doc["table5"]}
    assert set(t5) == {"stack", "row", "average"}
    assert t5["row"]["setting"] == "real" and t5["row"]["paper_success_rate"] == 0.30
    assert t5["average"]["success_rate"] == pytest.approx((1.0 + 0.0) / 2)
    assert t5["average"]["paper_progress"] == 0.82
    for f in ("tables.json", "table2.json", "table4.json", "table5.json", "comparisons.json",
              "figure6.png", "profiles.png"):
        assert (tmp_path / "out" / f).stat().st_size > 0, f
    assert json.loads((tmp_path / "out" / "tables.json").read_text()) == doc


def test_table4_values_and_paper_difference() -> None:
    df = loading.validate_trials(pd.DataFrame(sim_rows()))
    t4 = tables.build_table4(df).set_index("method")
    ccd = t4.loc["ssr_ccd"]
    assert ccd.success_rate == pytest.approx(2 / 3)
    assert ccd.success_per_train_step == pytest.approx(2 / 3)  # 0 train steps
    assert ccd.success_per_annotated_action == pytest.approx(2 / 3 / 12)
    assert ccd.paper_success_rate == 0.36
    assert ccd.diff_success_rate == pytest.approx(2 / 3 - 0.36)
    assert ccd.diff_annotated_actions == 0


def test_table5_labels_proxy_and_real() -> None:
    rows = [trial("ssr_ccd", "stack", [1, 2, 3, 4], True, t, env=e)
            for e in ("shifted", "real", "sim") for t in range(2)]
    t5 = tables.build_table5(loading.validate_trials(pd.DataFrame(rows)))
    labels = dict(zip(t5["env"], t5["setting"]))
    assert labels == {"shifted": "sim-to-real proxy", "real": "real"}
    assert list(t5["task"]) == ["stack", "average", "stack", "average"]


def test_paired_mcnemar_with_holm() -> None:
    a = [True] * 6 + [False] + [True] * 3
    b = [False] * 6 + [True] + [True] * 3
    rows = [trial("ssr_ccd", "stack", [1, 4] if s else [1, 2], s, t) for t, s in enumerate(a)]
    rows += [trial("ssr_l2cd", "stack", [1, 4] if s else [1, 2], s, t) for t, s in enumerate(b)]
    rows += [trial("transporter", "stack", [1, 2], False, t) for t in range(10)]
    cmp = tables.paired_comparisons(loading.validate_trials(pd.DataFrame(rows)))
    row = cmp[(cmp.method_b == "ssr_l2cd") & (cmp.task == "stack")].iloc[0]
    assert (row.b10, row.b01, row.pairs, row.seeds) == (6, 1, 10, 1)
    assert row.p == pytest.approx(0.125)
    assert list(cmp["p_holm"]) == pytest.approx(list(metrics.holm(cmp["p"].to_numpy())))
    assert len(cmp) == 4  # 2 comparisons x (stack + pooled)


def test_latex_is_escaped_and_markdown_renders(tmp_path: Path, capsys) -> None:
    runs = tmp_path / "runs"
    write_index(runs, sim_rows())
    rc, out, _ = run_main([str(runs), "--format", "latex", "--out", str(tmp_path)], capsys)
    assert rc == 0 and "\\begin{tabular}" in out and "\\toprule" in out
    body = "\n".join(line for line in out.splitlines() if not line.startswith("%"))   # comments may say anything
    assert "ssr\\_ccd" in out and re.search(r"(?<!\\)ssr_ccd", body) is None
    assert (tmp_path / "table2.tex").read_text().count("ssr\\_l2cd") == 2
    assert out.isascii() and "2/3 & 67 & 24" in out  # k/n, ours and the paper's, in %
    rc, out, _ = run_main([str(runs), "--format", "latex", "--columns", "rate,interval"], capsys)
    assert "$\\pm$ 16.7" in out  # progress SE of 4, 4 and 2 of 4, in %
    rc, out, _ = run_main([str(runs), "--out", str(tmp_path)], capsys)
    assert rc == 0 and "| stack" in out and "2/3 · 0.67 [0.21, 0.94]" in out
    assert "–" in out  # unstack recoveries
    assert "Seeds" not in out  # one training run: the tables look as they did before seeds


def test_csv_and_parquet_inputs_agree(tmp_path: Path) -> None:
    df = pd.DataFrame(sim_rows())
    df.assign(progress_seq=df["progress_seq"].map(lambda s: " ".join(map(str, s)))).to_csv(
        tmp_path / "t.csv", index=False)
    df.to_parquet(tmp_path / "t.parquet")
    a = tables.build_table2(loading.load_trials(trials_files=[tmp_path / "t.csv"]))
    b = tables.build_table2(loading.load_trials(trials_files=[tmp_path / "t.parquet"]))
    pd.testing.assert_frame_equal(a, b)
    (tmp_path / "t.txt").write_text("x")
    with pytest.raises(loading.TrialDataError, match="unsupported format"):
        loading.read_trials_file(tmp_path / "t.txt")


def test_bad_external_table_exits_1_naming_the_column(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.csv"
    pd.DataFrame(sim_rows()).drop(columns=["ideal_actions"]).to_csv(bad, index=False)
    rc, _, err = run_main(["--trials", str(bad)], capsys)
    assert rc == 1 and "ideal_actions" in err


def fake_record_module(calls: list[str]) -> types.ModuleType:
    """Stand-in for ssr.records: reads a JSON row; "garbage" content is a corrupt record."""
    mod = types.ModuleType("ssr.records")

    class RecordError(Exception):
        pass

    def read_trial_summary(path):
        calls.append(Path(path).name)
        text = Path(path).read_text()
        if text == "garbage":
            raise RecordError(f"{path}: truncated")
        return json.loads(text)

    mod.RecordError, mod.read_trial_summary = RecordError, read_trial_summary
    return mod


def make_records(root: Path) -> list[dict]:
    d = root / "ssr_ccd" / "stack"
    d.mkdir(parents=True)
    rows = [trial("ssr_ccd", "stack", [1, 2, 3, 4], True, t) for t in range(2)]
    for t, r in enumerate(rows):
        (d / f"trial_{t:03d}.mcap").write_text(json.dumps(r))
    return rows


def test_corrupt_and_tmp_records_counted_in_one_warning(tmp_path, monkeypatch, capsys) -> None:
    # A stand-in reader pins the counting logic; the real-MCAP version is the last test below.
    calls: list[str] = []
    monkeypatch.setitem(sys.modules, "ssr.records", fake_record_module(calls))
    make_records(tmp_path)
    d = tmp_path / "ssr_ccd" / "stack"
    (d / "trial_002.mcap").write_text("garbage")
    (d / "trial_003.mcap.tmp").write_text("in flight")
    with pytest.warns(loading.AnalysisWarning) as got:
        rows = loading.load_runs_dir(tmp_path)
    assert len(got) == 1
    msg = str(got[0].message)
    assert "1 corrupt/truncated record(s) (ssr_ccd/stack/trial_002.mcap)" in msg
    assert "1 incomplete *.mcap.tmp" in msg
    assert "warning:" in capsys.readouterr().err
    assert sorted(r["trial"] for r in rows) == [0, 1]
    assert rows[0]["path"] == "ssr_ccd/stack/trial_000.mcap"


def test_index_freshness(tmp_path, monkeypatch) -> None:
    calls: list[str] = []
    monkeypatch.setitem(sys.modules, "ssr.records", fake_record_module(calls))
    rows = make_records(tmp_path)
    index = write_index(tmp_path, rows)  # rows without "path": matched by (method, fold, trial)
    assert len(loading.load_runs_dir(tmp_path)) == 2
    calls.clear()
    write_index(tmp_path, [dict(rows[0], path="ssr_ccd/stack/trial_000.mcap")])
    assert len(loading.load_runs_dir(tmp_path)) == 2  # trial_001 missing from the index: rebuilt
    assert calls == ["trial_000.mcap", "trial_001.mcap"]
    calls.clear()
    write_index(tmp_path, [dict(r, path=f"ssr_ccd/stack/trial_{i:03d}.mcap")
                           for i, r in enumerate(rows)])
    # fresh: its rows are used, each checked against its record's summary (tests/test_loading_trust.py)
    assert len(loading.load_runs_dir(tmp_path)) == 2 and calls == ["trial_000.mcap", "trial_001.mcap"]
    calls.clear()
    past = index.stat().st_mtime - 10
    os.utime(index, (past, past))  # a record newer than the index: stale
    loading.load_runs_dir(tmp_path)
    assert len(calls) == 2


def test_index_rows_whose_record_is_gone_make_it_stale(tmp_path, monkeypatch) -> None:
    # A record deleted (to be redone) or moved to .damaged/ after it was indexed must not be
    # counted from its old index row: the index is rebuilt from the records that exist.
    calls: list[str] = []
    monkeypatch.setitem(sys.modules, "ssr.records", fake_record_module(calls))
    rows = make_records(tmp_path)
    paths = [f"ssr_ccd/stack/trial_{i:03d}.mcap" for i in range(2)]
    write_index(tmp_path, [dict(r, path=p) for r, p in zip(rows, paths)])
    (tmp_path / paths[1]).unlink()
    got = loading.load_runs_dir(tmp_path)
    assert sorted(r["trial"] for r in got) == [0] and calls == ["trial_000.mcap"]
    # The same for an index without paths (rows matched by method, fold, policy seed, trial).
    make = tmp_path / "nopath"
    rows = make_records(make)
    write_index(make, [dict(r, path=None) for r in rows])
    (make / paths[1]).unlink()
    calls.clear()
    assert sorted(r["trial"] for r in loading.load_runs_dir(make)) == [0]
    # An index alone (results/cpu: no records beside it) is still read as it is.
    alone = tmp_path / "alone"
    write_index(alone, [dict(r, path=p) for r, p in zip(rows, paths)])
    calls.clear()
    assert len(loading.load_runs_dir(alone)) == 2 and calls == []


@pytest.mark.slow
def test_empty_input_exits_2_with_hint(tmp_path: Path) -> None:
    proc = run_cli(REPO / "analysis" / "tables.py", tmp_path / "nothing", cwd=tmp_path)
    assert proc.returncode == 2
    assert str(tmp_path / "nothing") in proc.stderr
    assert "python -m ssr.sweep method=ssr_ccd fold=all" in proc.stderr


def test_thousand_trials_build_every_table(tmp_path: Path, capsys) -> None:
    rng = np.random.default_rng(0)
    rows = []
    for m in ("ssr_ccd", "ssr_l2cd", "transporter", "spot_q"):
        for task in ("stack", "unstack", "row", "vertical_square"):
            for env in ("sim", "shifted"):
                for t in range(32):
                    seq = list(np.clip(np.cumsum(rng.choice([-1, 0, 1], 8)) + 1, 1, 4))
                    ok = bool(seq[-1] == 4)
                    rows.append(trial(m, task, [int(s) for s in seq], ok, t, env=env))
    rows = rows[:1000]
    write_index(tmp_path / "runs", rows)
    start = time.process_time()  # CPU time: the machine may be busy with other work
    rc, out, _ = run_main([str(tmp_path / "runs"), "--format", "json", "--out",
                           str(tmp_path / "out")], capsys)
    elapsed = time.process_time() - start
    with capsys.disabled():
        print(f"\n1,000 trials -> tables + figures in {elapsed:.2f} s of CPU")
    # Speed is a figure, not a test (it is printed above and quoted in the README).
    assert rc == 0 and sum(r["trials"] for r in json.loads(out)["table2"]) == 1000
    assert (tmp_path / "out" / "figure6.png").exists()


def test_real_mcap_records_with_a_truncated_one(tmp_path: Path, capsys) -> None:
    record = pytest.importorskip("ssr.records")
    d = tmp_path / "ssr_ccd" / "stack"
    rows = [trial("ssr_ccd", "stack", [1, 2, 3, 4], True, 0),
            trial("ssr_ccd", "stack", [1, 2, 1, 2], False, 1)]
    for r in rows:
        r["progress_seq"] = [int(p) for p in r["progress_seq"].split()]
        with record.TrialWriter(d / f"trial_{r['trial']:03d}.mcap", {"trial": r}) as w:
            w.log_summary(r)
    data = (d / "trial_001.mcap").read_bytes()
    (d / "trial_002.mcap").write_bytes(data[: len(data) // 2])  # truncated
    (d / "trial_003.mcap.tmp").write_bytes(data[:100])  # in flight
    with pytest.warns(loading.AnalysisWarning, match=r"1 corrupt/truncated .*trial_002.*1 incomplete"):
        loaded = loading.load_runs_dir(tmp_path)
    assert sorted(r["trial"] for r in loaded) == [0, 1]
    capsys.readouterr()
    rc, out, err = run_main([str(tmp_path), "--format", "json", "--out", str(tmp_path / "o")],
                            capsys)
    assert rc == 0 and len(others(x for x in err.splitlines() if x.startswith("warning:"))) == 1
    (cell,) = json.loads(out)["table2"]
    assert (cell["trials"], cell["successes"], cell["recovery"]) == (2, 1, 0.0)


@pytest.mark.parametrize("method", ["transporter", "ssr_l2cd", "ssr_ccd"])
def test_paper_table2_text_averages_to_table4(method: str) -> None:
    """Data entry check: Sec. C.3's per-task values average to Table 4 (as rounded there)."""
    cells = [paper.table2_values(method, t) for t in ("stack", "unstack", "row", "vertical_square")]
    t4 = paper.table4_values(method)
    for key in ("success_rate", "progress"):
        assert np.mean([c[key] for c in cells]) == pytest.approx(t4[key], abs=0.005)
    rec = np.mean([c["recovery"] for c in cells if c["recovery"] is not None])
    # The paper's one inconsistency: SSR-CCD's per-task recoveries average 0.22, Table 4 says 0.19.
    assert rec == pytest.approx(0.22 if method == "ssr_ccd" else t4["recovery"], abs=0.005)



# --- policy seeds and the two sweep layouts --------------------------------------------------
def seeded_rows(outcomes: dict[int, list[bool]], method: str = "ssr_ccd",
                task: str = "stack") -> list[dict]:
    """Rows of one method and task for several policy seeds (trial t of every seed: same scene)."""
    return [trial(method, task, [1, 2, 3, 4] if ok else [1, 2, 1, 2], ok, t, policy_seed=s)
            for s, oks in outcomes.items() for t, ok in enumerate(oks)]


def test_old_and_new_sweep_layouts(tmp_path, monkeypatch) -> None:
    calls: list[str] = []
    monkeypatch.setitem(sys.modules, "ssr.records", fake_record_module(calls))
    old, new = tmp_path / "old", tmp_path / "new"
    make_records(old)  # OUT/<method>/<fold>/trial_NNN.mcap, rows without policy_seed
    for s in (0, 1):  # OUT/<method>/<fold>/s<k>/trial_NNN.mcap; the seed only in the path
        d = new / "ssr_ccd" / "stack" / f"s{s}"
        d.mkdir(parents=True)
        for t in range(2):
            (d / f"trial_{t:03d}.mcap").write_text(json.dumps(
                trial("ssr_ccd", "stack", [1, 2, 3, 4] if s == 0 else [1, 2], s == 0, t)))
    assert {r["policy_seed"] for r in loading.load_runs_dir(old)} == {0}
    rows = loading.load_runs_dir(new)
    assert sorted((r["policy_seed"], r["trial"]) for r in rows) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert rows[0]["path"] == "ssr_ccd/stack/s0/trial_000.mcap"
    t2 = tables.build_table2(loading.load_trials([new]))
    assert (t2.loc[0, "seeds"], t2.loc[0, "trials"], t2.loc[0, "success_rate"]) == (2, 4, 0.5)
    assert t2.loc[0, "seed_values"]["1"]["success_rate"] == 0.0
    with pytest.raises(loading.TrialDataError, match="policy_seed"):  # seed 0 twice: same trial key
        loading.load_trials([old, new])
    # An index without paths matches records by (method, fold, policy_seed, trial).
    write_index(new, [dict(r, policy_seed=r["policy_seed"]) | {"path": None} for r in rows])
    calls.clear()
    assert len(loading.load_runs_dir(new)) == 4 and calls == []
    write_index(new, [dict(r, policy_seed=0) | {"path": None} for r in rows[:2]])
    assert len(loading.load_runs_dir(new)) == 4 and len(calls) == 4  # s1 missing: rebuilt


def test_damaged_recovered_and_duplicated_records(tmp_path, monkeypatch) -> None:
    calls: list[str] = []
    monkeypatch.setitem(sys.modules, "ssr.records", fake_record_module(calls))
    rows = make_records(tmp_path)
    d = tmp_path / "ssr_ccd" / "stack"
    (d / "trial_000.recovered.mcap").write_text(json.dumps(rows[0]))  # `record recover` output
    (tmp_path / ".damaged").mkdir()
    (tmp_path / ".damaged" / "trial_001.mcap").write_text("garbage")  # moved aside by a resume
    assert sorted(r["trial"] for r in loading.load_runs_dir(tmp_path)) == [0, 1]
    assert sorted(calls) == ["trial_000.mcap", "trial_001.mcap"]
    # An index holding one record twice (a redone trial appended again) is rebuilt, not refused.
    paths = [f"ssr_ccd/stack/trial_{i:03d}.mcap" for i in (0, 1, 1)]
    write_index(tmp_path, [dict(rows[min(i, 1)], path=p) for i, p in enumerate(paths)])
    calls.clear()
    assert len(loading.load_runs_dir(tmp_path)) == 2 and len(calls) == 2


def test_seed_bootstrap_on_a_hand_built_table() -> None:
    # ssr_ccd on stack, two policy seeds over the same 20 scenes: seed 0 solves 18, seed 1 solves
    # 2. The Table 2 cell is their mean (0.5); its interval resamples the seeds and the trials,
    # so it is much wider than the per-trial Wilson interval of 20/40.
    rows = seeded_rows({0: [t < 18 for t in range(20)], 1: [t < 2 for t in range(20)]})
    t2 = tables.build_table2(pd.DataFrame(rows))
    (cell,) = t2.to_dict("records")
    assert (cell["seeds"], cell["trials"], cell["successes"], cell["success_rate"]) == (2, 40, 20,
                                                                                         0.5)
    assert cell["seed_values"] == {"0": pytest.approx({"success_rate": 0.9, "action_efficiency":
                                                       0.9 * 6 / 6 + 0.1 * 6 / 6, "progress":
                                                       0.9 + 0.1 * 0.5, "recovery": 0.0}),
                                   "1": pytest.approx({"success_rate": 0.1, "action_efficiency":
                                                       1.0, "progress": 0.1 + 0.9 * 0.5,
                                                       "recovery": 0.0})}
    assert cell["seed_sd"]["success_rate"] == pytest.approx(math.sqrt(0.32))
    w_lo, w_hi = metrics.wilson_interval(20, 40)
    width = cell["success_ci_high"] - cell["success_ci_low"]
    assert width > 2.5 * (w_hi - w_lo)
    # The same 40 trials as one seed: Wilson, exactly as before seeds existed.
    one = tables.build_table2(pd.DataFrame([dict(r, policy_seed=0, trial=i)
                                            for i, r in enumerate(rows)])).iloc[0]
    assert (one.success_ci_low, one.success_ci_high) == pytest.approx((w_lo, w_hi))
    shown = render.display_table(t2, "table2")
    assert shown.loc[0, "Seeds"] == "2 (SD 0.57)"
    t4 = tables.build_table4(pd.DataFrame(rows)).iloc[0]
    assert t4.seeds == 2 and t4.success_ci_high - t4.success_ci_low == pytest.approx(width)


def test_mcnemar_pairs_on_policy_seed() -> None:
    a = seeded_rows({0: [True, True, False], 1: [True, False, False]}, "ssr_ccd")
    b = seeded_rows({0: [False, True, False], 1: [True, True, True]}, "ssr_l2cd")
    cmp = tables.paired_comparisons(pd.DataFrame(a + b))
    row = cmp[cmp.task == "stack"].iloc[0]
    # seed 0: A only on trial 0; seed 1: B only on trials 1, 2 -> 6 pairs, b10 = 1, b01 = 2.
    assert (row.pairs, row.seeds, row.b10, row.b01) == (6, 2, 1, 2)


def test_paired_test_over_seeds_counts_scenes_not_pairs() -> None:
    # ssr_ccd beats ssr_l2cd on the same 3 scenes with both seeds: 6 discordant pairs, but only
    # 3 independent scenes. Pooled McNemar would say p = 2/64; the scene-level exact sign-flip
    # test says 2/8. With one seed the two tests agree (2/8 for 3 of 3).
    a = seeded_rows({0: [True] * 3, 1: [True] * 3}, "ssr_ccd")
    b = seeded_rows({0: [False] * 3, 1: [False] * 3}, "ssr_l2cd")
    row = tables.paired_comparisons(pd.DataFrame(a + b)).query("task == 'stack'").iloc[0]
    assert (row.pairs, row.b10, row.b01) == (6, 6, 0)
    assert row.p == pytest.approx(2 / 8)
    one = tables.paired_comparisons(pd.DataFrame([r for r in a + b if r["policy_seed"] == 0]))
    assert one.query("task == 'stack'").iloc[0].p == pytest.approx(2 / 8)


def test_mcnemar_warns_about_trials_left_unpaired() -> None:
    # ssr_ccd has policy seeds 0 and 1, ssr_l2cd only seed 0: the paired test can use seed 0 only,
    # and says so instead of silently leaving seed 1's trials out. ssr_ccd's shifted-env trials
    # have no ssr_l2cd counterpart env at all: nothing to pair there, no warning about them.
    a = seeded_rows({0: [True, True, False], 1: [True, False, False]}, "ssr_ccd")
    a += [dict(r, env="shifted") for r in seeded_rows({0: [True, False]}, "ssr_ccd")]
    b = seeded_rows({0: [False, True, False]}, "ssr_l2cd")
    with pytest.warns(loading.AnalysisWarning, match=r"ssr_ccd vs ssr_l2cd: 3 of 6 ssr_ccd trials and 0 of "
                      r"3 ssr_l2cd trials .*no partner"):
        cmp = tables.paired_comparisons(pd.DataFrame(a + b))
    assert cmp[cmp.task == "stack"].iloc[0].pairs == 3
    with warnings.catch_warnings():
        warnings.simplefilter("error", loading.AnalysisWarning)  # fully paired: silent
        tables.paired_comparisons(pd.DataFrame(a[:6] + seeded_rows({0: [False] * 3, 1: [True] * 3},
                                                                    "ssr_l2cd")))


# --- paper-ready output ----------------------------------------------------------------------
def test_csv_is_one_tidy_table_that_round_trips_through_pandas(tmp_path, capsys) -> None:
    runs = tmp_path / "runs"
    write_index(runs, sim_rows() + seeded_rows({1: [True, False, True]}, "ssr_ccd", "row")
                + seeded_rows({0: [False, True, True]}, "ssr_ccd", "row"))
    rc, out, _ = run_main([str(runs), "--format", "csv"], capsys)
    assert rc == 0
    df = pd.read_csv(StringIO(out))
    assert tuple(df.columns) == render.LONG_COLUMNS
    assert set(df["table"]) == {"table2", "table4", "table4_costs", "comparisons", "orderings"}
    rc, js, _ = run_main([str(runs), "--format", "json"], capsys)
    doc = json.loads(js)
    t4 = {r["method"]: r for r in doc["table4"]}
    got = df[(df.table == "table4") & (df.method == "ssr_ccd") & (df.metric == "success_rate")
             & df.policy_seed.isna()].iloc[0]
    assert (got.value, got.ci_low, got.ci_high, got.paper) == pytest.approx(
        (t4["ssr_ccd"]["success_rate"], t4["ssr_ccd"]["success_ci_low"],
         t4["ssr_ccd"]["success_ci_high"], 0.36))
    assert got.fold == "average" and got.profile == "unknown" and got.env == "sim"
    row_seeds = df[(df.table == "table2") & (df.fold == "row") & df.policy_seed.notna()
                   & (df.metric == "success_rate")]
    assert sorted(zip(row_seeds.policy_seed, row_seeds.value)) == [(0, pytest.approx(2 / 3)),
                                                                    (1, pytest.approx(2 / 3))]
    sd = df[(df.table == "table2") & (df.fold == "row") & (df.metric == "success_rate_seed_sd")]
    assert sd.value.tolist() == [0.0]
    costs = df[(df.table == "table4_costs") & (df.method == "ssr_l2cd")]
    assert set(costs.metric) == {"train_steps", "annotated_actions", *paper.EFFICIENCY_KEYS}
    p = df[(df.table == "comparisons") & (df.fold == "all") & (df.metric == "p_holm")]
    assert len(p) == 1 and 0 < p.value.iloc[0] <= 1
    (tmp_path / "out").mkdir()
    run_main([str(runs), "--format", "csv", "--out", str(tmp_path / "out")], capsys)
    assert sorted(os.listdir(tmp_path / "out")) == ["figure6.pdf", "figure6.png", "profiles.pdf",
                                                    "profiles.png", "tables.csv"]
    assert (tmp_path / "out" / "tables.csv").read_text() == out


def _decisive_terms(trials, task: str) -> metrics.Terms:
    """Per trial: (pair decisions without a tie, pair decisions)."""
    pairs = np.asarray(trials["pair_decisions"], dtype=float)
    return pairs - np.asarray(trials["tied_decisions"], dtype=float), pairs


def test_a_metric_defined_here_is_computed_and_rendered(tmp_path, monkeypatch, capsys) -> None:
    # A new metric is one Metric in the registry: nothing in analysis/ names it, yet every table,
    # the JSON, the CSV, the markdown and Figure 6 carry it (default interval: the bootstrap).
    decisive = metrics.Metric("decisive", "Decisive", _decisive_terms, short="Untied")
    monkeypatch.setitem(metrics.METRICS, decisive.name, decisive)
    rows = sim_rows()
    for r in rows:
        r.update(pair_decisions=r["n_actions"], tied_decisions=r["trial"])
    runs = tmp_path / "runs"
    write_index(runs, rows)
    rc, out, _ = run_main([str(runs), "--format", "json", "--out", str(tmp_path / "out")], capsys)
    assert rc == 0 and (tmp_path / "out" / "figure6.png").stat().st_size > 0
    doc = json.loads(out)
    cell = {(r["method"], r["task"]): r for r in doc["table2"]}[("ssr_ccd", "stack")]
    # trials of 6, 6 and 7 actions with 0, 1 and 2 ties: (6 + 5 + 5) / (6 + 6 + 7)
    assert cell["decisive"] == pytest.approx(16 / 19) == cell["seed_values"]["0"]["decisive"]
    assert cell["decisive_ci_low"] <= cell["decisive"] <= cell["decisive_ci_high"]
    assert cell["seed_sd"]["decisive"] is None  # one seed
    average = {r["method"]: r for r in doc["table4"]}["ssr_ccd"]
    assert average["decisive"] == pytest.approx((16 / 19 + 16 / 19) / 2)  # unstack: the same trials
    rc, md, _ = run_main([str(runs), "--format", "markdown"], capsys)
    table2 = md.split("# Table 4")[0]
    assert "| Decisive " in table2 and f"{16 / 19:.2f} [" in table2
    rc, csv, _ = run_main([str(runs), "--format", "csv"], capsys)
    long = pd.read_csv(StringIO(csv))
    got = long[(long.table == "table2") & (long.method == "ssr_ccd") & (long.fold == "stack")
               & (long.metric == "decisive")]
    assert got.value.tolist() == pytest.approx([16 / 19] * 2)  # the cell and its seed 0
    assert got.ci_low.notna().sum() == 1
    fig = figure.figure6(tables.build_table4(pd.DataFrame(rows)))
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()][-1] == "Untied"
    with pytest.raises(ValueError, match="registered already"):
        metrics.register(decisive)


def tex_engine() -> list[str] | None:
    if shutil.which("pdflatex"):
        return ["pdflatex", "-interaction=nonstopmode", "-halt-on-error"]
    if shutil.which("tectonic"):
        return ["tectonic", "--keep-logs"]
    return None


@pytest.mark.slow
def test_latex_compiles_with_plain_pdflatex(tmp_path, capsys) -> None:
    engine = tex_engine()
    if engine is None:
        pytest.skip("no TeX engine (apt-get install texlive-latex-base texlive-latex-recommended)")
    runs = tmp_path / "runs"
    rows = sim_rows() + [trial("ssr_ccd", "row", [1, 2, 3, 4], True, t, env="shifted",
                               profile="smoke") for t in range(2)]
    write_index(runs, rows)
    rc, out, _ = run_main([str(runs), "--format", "latex"], capsys)
    assert rc == 0 and "warning: profile smoke" in out  # a comment line in the LaTeX
    doc = tmp_path / "doc.tex"
    doc.write_text("\\documentclass{article}\n\\usepackage{booktabs}\n\\begin{document}\n"
                   + out + "\\end{document}\n")
    proc = subprocess.run(engine + [doc.name], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:]
    assert (tmp_path / "doc.pdf").stat().st_size > 1000
    assert "Overfull \\hbox" not in (tmp_path / "doc.log").read_text(errors="replace")


def test_bad_out_and_binary_csv_give_one_line(tmp_path, capsys) -> None:
    runs = tmp_path / "runs"
    write_index(runs, sim_rows())
    afile = tmp_path / "afile"
    afile.write_text("x")
    rc, out, err = run_main([str(runs), "--out", str(afile)], capsys)
    assert rc == 2 and out == "" and err.count("\n") == 1
    assert "is a file, not a folder" in err and str(afile) in err
    binary = tmp_path / "trials.csv"
    binary.write_bytes(bytes(range(256)) * 8)
    rc, out, err = run_main(["--trials", str(binary)], capsys)
    assert rc == 1 and out == "" and err.count("\n") == 1
    assert "not readable as a UTF-8 text CSV" in err and str(binary) in err


def test_nothing_is_written_without_out(tmp_path, capsys) -> None:
    runs = tmp_path / "runs"
    write_index(runs, sim_rows())
    before = sorted(p.name for p in runs.iterdir())
    for fmt in render.EXT:
        rc, out, err = run_main([str(runs), "--format", fmt], capsys)
        assert rc == 0 and out and "wrote" not in err
    assert sorted(p.name for p in runs.iterdir()) == before == ["index.jsonl"]


def test_profile_warning_only_for_non_paper_profiles(tmp_path, capsys) -> None:
    for profile, warned in (("smoke", True), ("paper", False), (None, False)):
        runs = tmp_path / str(profile)
        write_index(runs, [dict(r, profile=profile) for r in sim_rows()])
        rc, out, err = run_main([str(runs), "--format", "json"], capsys)
        assert rc == 0
        assert ("warning: profile smoke is compared with the paper" in err) == warned
        assert len(others(json.loads(out)["warnings"])) == int(warned)
        assert json.loads(out)["profiles"] == [profile or "unknown"]


# --- Figure 6 --------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [6, 11, 21, 22])
@pytest.mark.parametrize("all_", [False, True])
def test_figure6_never_crashes_at_the_edges(n: int, all_: bool, tmp_path: Path) -> None:
    # 0 or n of n successes, as ssr.sweep method=random fold=stack trials=11 produced.
    rows = [trial("random", "stack", [1, 2, 3, 4] if all_ else [1, 2, 1], all_, t)
            for t in range(n)]
    t4 = tables.build_table4(pd.DataFrame(rows))
    assert t4.success_ci_low[0] <= t4.success_rate[0] <= t4.success_ci_high[0]
    path = figure.write_figure6(t4, tmp_path / "f.png")
    assert path.stat().st_size > 1000
    assert figure.error_lengths(1.0, 0.6, 0.9999999999999999) == (0.4, 0.0)


def _bar_colour(ax, method: str) -> tuple:
    (bars,) = [c for c in ax.containers if c.get_label() == method]
    return mcolors.to_rgba(bars.patches[0].get_facecolor())


def test_figure6_colours_seeds_table5_and_labels() -> None:
    rows = seeded_rows({0: [True, False] * 3, 1: [True] * 6}, "ssr_ccd")
    rows += seeded_rows({0: [False] * 6}, "ssr_l2cd")
    rows += [trial("ssr_ccd", "stack", [1, 4], True, t, env="shifted") for t in range(4)]
    t4 = tables.build_table4(pd.DataFrame(rows))
    fig = figure.figure6(t4)
    sim, shifted = fig.axes
    assert _bar_colour(sim, "ssr_ccd") == _bar_colour(shifted, "ssr_ccd")  # same in every panel
    assert _bar_colour(sim, "ssr_ccd") != _bar_colour(sim, "ssr_l2cd")
    for ax in (sim, shifted):
        assert ax.get_xlabel() and ax.get_ylabel()
    (seeds,) = [c for c in sim.collections if c.get_label() == "per-seed value"]
    assert sorted(seeds.get_offsets()[:, 1].tolist()) == pytest.approx([0.5, 1.0])
    (t5,) = [c for c in shifted.collections if c.get_label() == "paper (Table 5, real robot)"]
    ref = paper.table5_values("average")
    assert t5.get_offsets()[:, 1].tolist() == pytest.approx(
        [ref["success_rate"], ref["action_efficiency"], ref["progress"], ref["recovery"]])
    assert not [c for c in sim.collections if c.get_label() == "paper (Table 5, real robot)"]
    prof = figure.profiles_figure(summary.run_scores(pd.DataFrame(rows)))
    lines = {line.get_label(): line for line in prof.axes[0].get_lines()}
    assert set(lines) == {"ssr_l2cd (1 runs)", "ssr_ccd (2 runs)"}
    y = lines["ssr_ccd (2 runs)"].get_ydata()
    assert (y[0], y[100], y[-1]) == (1.0, 0.5, 0.0)  # runs 0.5 and 1.0 above tau 0, 0.5, 1


# --- the committed comparison ----------------------------------------------------------------
def test_committed_cpu_results_still_build(tmp_path, capsys) -> None:
    """results/cpu-v1 (old layout, no policy_seed, no records) gives the committed numbers (made
    with the earlier progress scoring, --topple-scoring project)."""
    committed = json.loads((REPO / "results" / "cpu-v1" / "tables.json").read_text())
    rc, out, err = run_main([str(REPO / "results" / "cpu-v1"), "--format", "json", "--out",
                             str(tmp_path), "--topple-scoring", "project"], capsys)
    assert rc == 0 and "profile cpu is compared with the paper" in err
    doc = json.loads(out)
    key = lambda r: (r["method"], r.get("task"), r["env"])  # noqa: E731
    for name in ("table2", "table4", "table5"):
        ours = {key(r): r for r in doc[name]}
        assert set(ours) == {key(r) for r in committed[name]}, name
        for r in committed[name]:
            for m in ("trials", "successes", "success_rate", "success_ci_low", "action_efficiency",
                      "progress", "progress_se", "recovery"):
                assert ours[key(r)][m] == pytest.approx(r[m], abs=1e-12), (name, key(r), m)
    assert sorted(os.listdir(tmp_path)) == sorted(
        ["tables.json", "table2.json", "table4.json", "table5.json", "comparisons.json", "orderings.json",
         "figure6.png", "profiles.png", "figure6.pdf", "profiles.pdf", "waterfall.md",
         "waterfall.png"])


def test_committed_table4_draws_seeds_jointly() -> None:
    """results/cpu/table4.json is today's rule: one seed draw shared by the four tasks (issue 21).
    SSR-CCD's seeds are good or bad on every task at once (per-seed averages 57 / 66 / 52 %), so
    its interval is wider than a per-task draw's [0.522, 0.652]."""
    committed = {r["method"]: r for r in json.loads((REPO / "results" / "cpu" / "table4.json")
                                                    .read_text()) if r["env"] == "sim"}
    trials = loading.load_trials([REPO / "results" / "cpu"])
    ccd = trials[(trials["method"] == "ssr_ccd") & (trials["env"] == "sim")]
    avg = summary.average_over_tasks(ccd)
    for c in ("success_rate", "success_ci_low", "success_ci_high", "progress_se"):
        assert avg[c] == pytest.approx(committed["ssr_ccd"][c], abs=1e-12), c
    assert (avg["success_ci_low"], avg["success_ci_high"]) == pytest.approx((0.51, 0.67), abs=1e-9)


def test_tie_rate_pools_tied_over_pair_decisions():
    import math

    import pandas as pd

    from analysis.summary import tie_rate
    rows = pd.DataFrame({"tied_decisions": [1, 2, 0], "pair_decisions": [10, 10, 0]})
    assert tie_rate(rows) == pytest.approx(3 / 20)
    assert math.isnan(tie_rate(pd.DataFrame({"success": [True]})))           # older rows: no column
    assert math.isnan(tie_rate(pd.DataFrame({"tied_decisions": [0], "pair_decisions": [0]})))


def test_paper_orderings_are_checked_per_seed() -> None:
    # Row: ssr_ccd beats transporter with seed 0 (3 vs 1 of 4) and loses with seed 1 (1 vs 2);
    # on the seed mean (0.5 vs 0.375) it still holds. Unstack: transporter >= ssr_ccd, a tie holds.
    rows = (seeded_rows({0: [1, 1, 1, 0], 1: [1, 0, 0, 0]}, "ssr_ccd", "row")
            + seeded_rows({0: [1, 0, 0, 0], 1: [1, 1, 0, 0]}, "transporter", "row")
            + seeded_rows({0: [1, 1]}, "ssr_ccd", "unstack")
            + seeded_rows({0: [1, 1]}, "transporter", "unstack"))
    for r in rows:
        r["success"] = bool(r["success"])
    out = tables.build_all(pd.DataFrame(rows))["orderings"]
    row = out[(out.task == "row")].iloc[0]
    assert row.ordering == "ssr_ccd > transporter" and row.seeds == [0, 1]
    assert (row.successes_a, row.successes_b, row.holds) == ([3, 1], [1, 2], [True, False])
    assert not row.holds_every_seed and row.holds_on_mean
    assert (row.paper_a, row.paper_b) == (0.30, 0.02)
    un = out[out.task == "unstack"].iloc[0]
    assert un.ordering == "transporter >= ssr_ccd" and un.holds == [True] and un.holds_every_seed
    assert set(out.task) == {"row", "unstack"}  # no ssr_l2cd rows: its orderings are skipped
    shown = render.shown_frame({"orderings": out}, "orderings")
    assert shown.iloc[0]["Per seed (successes)"] == "s0: 3 vs 1 of 4 (holds); s1: 1 vs 2 of 4 (FAILS)"
