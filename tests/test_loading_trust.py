"""Readers that verify (issue 23, D10/D11/SEC1/SEC2 and mixed cells): the tables never report an
index row its record contradicts, a record away from its place, or a path outside the folder."""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest

from analysis.loading import load_runs_dir, load_trials, misplaced

record = pytest.importorskip("ssr.records")


def _summary(method: str, fold: str, trial: int, success: bool, config: str | None = "c" * 64, **kw) -> dict:
    return {"method": method, "fold": fold, "task": fold, "env": "sim", "trial": trial, "seed": 101000 + trial,
            "policy_seed": 0, "success": success, "n_actions": 3, "ideal_actions": 4,
            "max_progress": 4 if success else 2, "progress_seq": [2, 3, 4] if success else [1, 2, 2],
            "had_reversal": False, "train_steps": 0, "annotated_actions": 0, "initial_progress": 1,
            "end_reason": "success" if success else "budget", "redraws": 0, "tied_decisions": 0,
            "pair_decisions": 0, "profile": "smoke", "wall_s": 1.0,
            "path": f"{method}/{fold}/s0/trial_{trial:03d}.mcap", "fingerprint": f"{trial:064d}", "config": config,
            **kw}


def _write(root: Path, summary: dict, at: str | None = None) -> Path:
    """The record of ``summary`` at ``at`` (default: its own path), always inside ``root``."""
    path = (root / (at or summary["path"])).resolve()
    assert path.is_relative_to(root.resolve()), path      # a test never writes outside its folder
    with record.TrialWriter(path, {"trial": {"trial": summary["trial"]}}) as w:
        w.log_summary(summary)
    return path


def _sweep(root: Path, successes=(True, False, True, True, False, True)) -> list[dict]:
    rows = [_summary("oracle", "row", t, ok) for t, ok in enumerate(successes)]
    for r in rows:
        _write(root, r)
    (root / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return rows


def _load(root: Path) -> tuple[list[dict], list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rows = load_runs_dir(root)
    return rows, [str(w.message) for w in caught]


def test_a_doctored_index_row_is_replaced_by_its_record(tmp_path):
    """D10: a flipped success in index.jsonl was reported as it stood (2/6 where records say 4/6)."""
    rows = _sweep(tmp_path)
    rows[0]["success"] = False
    (tmp_path / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    got, said = _load(tmp_path)
    assert sum(r["success"] for r in got) == 4
    assert any("1 row(s) disagree with their records" in m and "success False in the index" in m for m in said)


def test_a_record_away_from_its_place_is_skipped(tmp_path):
    """D11: a stack record copied to a row path counted under the fold its summary names."""
    _sweep(tmp_path, successes=(True, False))
    (tmp_path / "index.jsonl").unlink()
    _write(tmp_path, _summary("oracle", "stack", 1, True), at="oracle/row/s0/trial_001.mcap")
    got, said = _load(tmp_path)
    assert [(r["fold"], r["trial"]) for r in got] == [("row", 0)]
    assert any("skipped 1 record(s) whose summary does not match their place" in m and "fold 'stack'" in m
               for m in said)
    assert misplaced({"path": "oracle/row/s0/trial_001.mcap", "method": "oracle", "fold": "row",
                      "policy_seed": 0, "env": "sim", "trial": 1}) is None


def test_no_path_leaves_the_folder(tmp_path):
    """SEC1/SEC2: a record's own summary path was believed (report.py read /etc/passwd), and an
    index row could point anywhere."""
    _sweep(tmp_path, successes=(True,))
    (tmp_path / "index.jsonl").unlink()
    _write(tmp_path, _summary("oracle", "row", 1, True, path="../../../../etc/passwd"),
           at="oracle/row/s0/trial_001.mcap")
    got, _ = _load(tmp_path)
    assert sorted(r["path"] for r in got) == ["oracle/row/s0/trial_000.mcap", "oracle/row/s0/trial_001.mcap"]
    rows = [_summary("oracle", "row", 0, True), _summary("oracle", "row", 1, True, path="/etc/passwd")]
    other = tmp_path / "indexonly"
    other.mkdir()
    (other / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    got, said = _load(other)
    assert [r["trial"] for r in got] == [0] and any("path leaves" in m for m in said)


def test_a_cell_of_two_configs_is_flagged(tmp_path):
    """K3/CF5 read side: trials of two configs in one cell (a partial overwrite=changed)."""
    rows = [_summary("oracle", "row", t, True, config=("a" if t < 2 else "b") * 64) for t in range(4)]
    (tmp_path / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    with pytest.warns(UserWarning, match=r"1 cell\(s\) hold trials made with different inputs \(e.g. smoke/oracle/row"):
        load_trials([tmp_path])
    rows = [_summary("oracle", "row", t, True, config=None) for t in range(2)]   # older rows: not compared
    (tmp_path / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_trials([tmp_path])


@pytest.mark.parametrize("col, value", [("trial", "inf"), ("seed", "1e30"), ("seed", "-inf")])
def test_a_non_finite_or_huge_integer_in_a_trials_file_is_named(tmp_path, col, value):
    """Issue 23: trial=inf gave a pandas traceback and seed=1e30 was cast silently."""
    import pandas as pd

    from analysis.loading import TrialDataError, read_trials_file

    row = {k: v for k, v in _summary("mine", "row", 0, True).items() if k != "config"}
    row["progress_seq"] = json.dumps(row["progress_seq"])
    df = pd.DataFrame([row]).astype({col: object})
    df.loc[0, col] = value
    df.to_csv(tmp_path / "mine.csv", index=False)
    with pytest.raises(TrialDataError, match=rf"column '{col}' has 1 bad value\(s\).*expected integers"):
        read_trials_file(tmp_path / "mine.csv")


def test_outputs_are_replaced_atomically(tmp_path):
    """Issue 23: the tables' and figures' files are written to a writer-unique temporary and
    renamed, so a reader never sees half a file and no temporary is left behind."""
    from ssr.core import files

    target = tmp_path / "t" / "tables.json"
    files.write_text(target, "old")
    with pytest.raises(RuntimeError):
        with files.replacing(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed mid-write")
    assert target.read_text() == "old" and sorted(p.name for p in target.parent.iterdir()) == ["tables.json"]
    files.write_text(target, "new")
    assert target.read_text() == "new" and len(list(target.parent.iterdir())) == 1
    plain = tmp_path / "plain.txt"
    plain.write_text("x")   # what open() gives a new file here: the replaced one reads the same
    assert target.stat().st_mode & 0o777 == plain.stat().st_mode & 0o777 == files.NEW_FILE_MODE
