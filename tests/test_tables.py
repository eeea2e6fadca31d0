"""Tables 2, 4, 5 from synthetic trial records: loading, JSON shape, escaping, warnings, speed."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis import io, metrics, paper, tables
from test_metrics import trial  # tests/ is on sys.path (rootdir import mode)

REPO = Path(__file__).resolve().parents[1]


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
    assert set(doc) == {"table2", "table4", "table5"}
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
    for f in ("table2.json", "table4.json", "table5.json", "comparisons.json", "figure6.png"):
        assert (tmp_path / "out" / f).stat().st_size > 0, f


def test_table4_values_and_paper_difference() -> None:
    df = io.validate_trials(pd.DataFrame(sim_rows()))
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
    t5 = tables.build_table5(io.validate_trials(pd.DataFrame(rows)))
    labels = dict(zip(t5["env"], t5["setting"]))
    assert labels == {"shifted": "sim-to-real proxy", "real": "real"}
    assert list(t5["task"]) == ["stack", "average", "stack", "average"]


def test_paired_mcnemar_with_holm() -> None:
    a = [True] * 6 + [False] + [True] * 3
    b = [False] * 6 + [True] + [True] * 3
    rows = [trial("ssr_ccd", "stack", [1, 4] if s else [1, 2], s, t) for t, s in enumerate(a)]
    rows += [trial("ssr_l2cd", "stack", [1, 4] if s else [1, 2], s, t) for t, s in enumerate(b)]
    rows += [trial("transporter", "stack", [1, 2], False, t) for t in range(10)]
    cmp = tables.paired_comparisons(io.validate_trials(pd.DataFrame(rows)))
    row = cmp[(cmp.method_b == "ssr_l2cd") & (cmp.task == "stack")].iloc[0]
    assert (row.b10, row.b01, row.pairs) == (6, 1, 10)
    assert row.p == pytest.approx(0.125)
    assert list(cmp["p_holm"]) == pytest.approx(list(metrics.holm(cmp["p"].to_numpy())))
    assert len(cmp) == 4  # 2 comparisons x (stack + pooled)


def test_latex_is_escaped_and_markdown_renders(tmp_path: Path, capsys) -> None:
    runs = tmp_path / "runs"
    write_index(runs, sim_rows())
    rc, out, _ = run_main([str(runs), "--format", "latex", "--out", str(tmp_path)], capsys)
    assert rc == 0 and "\\begin{tabular}" in out
    assert "ssr\\_ccd" in out and re.search(r"(?<!\\)ssr_ccd", out) is None
    assert (tmp_path / "table2.tex").read_text().count("ssr\\_l2cd") == 2
    rc, out, _ = run_main([str(runs), "--out", str(tmp_path)], capsys)
    assert rc == 0 and "| stack" in out and "2/3 · 0.67 [0.21, 0.94]" in out
    assert "–" in out  # unstack recoveries


def test_csv_and_parquet_inputs_agree(tmp_path: Path) -> None:
    df = pd.DataFrame(sim_rows())
    df.assign(progress_seq=df["progress_seq"].map(lambda s: " ".join(map(str, s)))).to_csv(
        tmp_path / "t.csv", index=False)
    df.to_parquet(tmp_path / "t.parquet")
    a = tables.build_table2(io.load_trials(trials_files=[tmp_path / "t.csv"]))
    b = tables.build_table2(io.load_trials(trials_files=[tmp_path / "t.parquet"]))
    pd.testing.assert_frame_equal(a, b)
    (tmp_path / "t.txt").write_text("x")
    with pytest.raises(io.TrialDataError, match="unsupported format"):
        io.read_trials_file(tmp_path / "t.txt")


def test_bad_external_table_exits_1_naming_the_column(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.csv"
    pd.DataFrame(sim_rows()).drop(columns=["ideal_actions"]).to_csv(bad, index=False)
    rc, _, err = run_main(["--trials", str(bad)], capsys)
    assert rc == 1 and "ideal_actions" in err


def fake_record_module(calls: list[str]) -> types.ModuleType:
    """Stand-in for ssr.record: reads a JSON row; "garbage" content is a corrupt record."""
    mod = types.ModuleType("ssr.record")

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
    monkeypatch.setitem(sys.modules, "ssr.record", fake_record_module(calls))
    make_records(tmp_path)
    d = tmp_path / "ssr_ccd" / "stack"
    (d / "trial_002.mcap").write_text("garbage")
    (d / "trial_003.mcap.tmp").write_text("in flight")
    with pytest.warns(io.AnalysisWarning) as got:
        rows = io.load_runs_dir(tmp_path)
    assert len(got) == 1
    msg = str(got[0].message)
    assert "1 corrupt/truncated record(s) (ssr_ccd/stack/trial_002.mcap)" in msg
    assert "1 incomplete *.mcap.tmp" in msg
    assert "warning:" in capsys.readouterr().err
    assert sorted(r["trial"] for r in rows) == [0, 1]
    assert rows[0]["path"] == "ssr_ccd/stack/trial_000.mcap"


def test_index_freshness(tmp_path, monkeypatch) -> None:
    calls: list[str] = []
    monkeypatch.setitem(sys.modules, "ssr.record", fake_record_module(calls))
    rows = make_records(tmp_path)
    index = write_index(tmp_path, rows)  # rows without "path": matched by (method, fold, trial)
    assert len(io.load_runs_dir(tmp_path)) == 2 and calls == []
    write_index(tmp_path, [dict(rows[0], path="ssr_ccd/stack/trial_000.mcap")])
    assert len(io.load_runs_dir(tmp_path)) == 2  # trial_001 missing from the index: rebuilt
    assert calls == ["trial_000.mcap", "trial_001.mcap"]
    calls.clear()
    write_index(tmp_path, [dict(r, path=f"ssr_ccd/stack/trial_{i:03d}.mcap")
                           for i, r in enumerate(rows)])
    assert len(io.load_runs_dir(tmp_path)) == 2 and calls == []
    past = index.stat().st_mtime - 10
    os.utime(index, (past, past))  # a record newer than the index: stale
    io.load_runs_dir(tmp_path)
    assert len(calls) == 2


def test_empty_input_exits_2_with_hint(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, str(REPO / "analysis" / "tables.py"),
                           str(tmp_path / "nothing")], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2
    assert str(tmp_path / "nothing") in proc.stderr
    assert "python -m ssr.sweep method=ssr_ccd fold=all" in proc.stderr


def test_thousand_trials_under_ten_seconds(tmp_path: Path, capsys) -> None:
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
    start = time.perf_counter()
    rc, out, _ = run_main([str(tmp_path / "runs"), "--format", "json", "--out",
                           str(tmp_path / "out")], capsys)
    elapsed = time.perf_counter() - start
    with capsys.disabled():
        print(f"\n1,000 trials -> tables + figure in {elapsed:.2f} s")
    assert rc == 0 and sum(r["trials"] for r in json.loads(out)["table2"]) == 1000
    assert elapsed < 10


def test_real_mcap_records_with_a_truncated_one(tmp_path: Path, capsys) -> None:
    record = pytest.importorskip("ssr.record")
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
    with pytest.warns(io.AnalysisWarning, match=r"1 corrupt/truncated .*trial_002.*1 incomplete"):
        loaded = io.load_runs_dir(tmp_path)
    assert sorted(r["trial"] for r in loaded) == [0, 1]
    capsys.readouterr()
    rc, out, err = run_main([str(tmp_path), "--format", "json", "--out", str(tmp_path / "o")],
                            capsys)
    assert rc == 0 and err.count("warning:") == 1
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
