"""analysis/reproduce.py: two runs of the same trials compared record by record (the noise floor)."""
from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

from test_record import METADATA, SUMMARY, make_trial, write_trial

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "analysis"))
import reproduce  # noqa: E402

ROW = {"method": "ssr_ccd", "fold": "row", "policy_seed": 0, "fingerprint": "f" * 64, "success": True,
       "n_actions": 3, "max_progress": 2, "end_reason": "budget", "progress_seq": [1, 1, 2, 2]}


def make_run(root: Path, trials: dict[int, dict | None], rows: dict[int, dict] | None = None) -> Path:
    """A sweep folder: index rows for trials 0.., a record for each trial given (None: row only)."""
    root.mkdir(parents=True)
    lines = []
    for t, trial in trials.items():
        row = {**ROW, "trial": t, "path": f"ssr_ccd/row/s0/trial_{t:03d}.mcap", **(rows or {}).get(t, {})}
        lines.append(json.dumps(row))
        if trial is not None:
            (root / row["path"]).parent.mkdir(parents=True, exist_ok=True)
            write_trial(root / row["path"], trial, metadata=METADATA)
    (root / "index.jsonl").write_text("\n".join(lines) + "\n")
    return root


def test_identical_records_decisions_physics_and_other_inputs_are_told_apart(tmp_path):
    base = make_trial(seed=1)
    for st in base["steps"]:                          # SSR's per-pair score matrices
        st["decision"].update(l2cd=[[0.5, 0.75]], A=[[10, 11]])
    moved = copy.deepcopy(base)                       # trial 1: the action of step 1 differs
    moved["steps"][1]["step"]["action"]["col"] += 1
    moved["steps"][1]["decision"].update(chosen=0, l2cd=[[0.5, 0.875]], A=[[10, 12]])
    physics = copy.deepcopy(base)                     # trial 2: same actions, other progress
    physics["steps"][2]["step"]["progress_after"] = 4
    a = make_run(tmp_path / "a", {0: base, 1: base, 2: base, 3: base})
    b = make_run(tmp_path / "b", {0: base, 1: moved, 2: physics, 3: base}, rows={3: {"fingerprint": "e" * 64}})
    comparisons, other = reproduce.compare_runs(a, b)
    kinds = {c.key[3]: (c.kind, c.step) for c in comparisons}
    assert kinds == {0: ("identical", None), 1: ("decision", 1), 2: ("physics", 2)}
    assert other == [("ssr_ccd", "row", 0, 3)]        # different inputs: not a reproduction
    detail = next(c.detail for c in comparisons if c.kind == "decision")
    assert detail == "max |dl2cd| 0.125; matches moved in pair(s) 0.1 (l2cd 0.75 -> 0.875); chosen pair 1 -> 0"
    text = reproduce.report(comparisons, other, a, b)
    assert ("3 trials with the same fingerprint: 1 identical, 1 with a different decision, "
            "1 with different physics") in text
    assert "1 trials have different fingerprints" in text


def test_runs_without_records_are_compared_on_their_index_rows(tmp_path):
    a = make_run(tmp_path / "a", {0: None, 1: None})
    b = make_run(tmp_path / "b", {0: None, 1: None},
                 rows={1: {"success": False, "progress_seq": [1, 1, 1, 2], "end_reason": "left_workspace"}})
    comparisons, _ = reproduce.compare_runs(a, b)
    assert [(c.kind, c.step) for c in comparisons] == [("identical", None), ("index", 2)]
    assert "success differs in 1" in reproduce.report(comparisons, [], a, b)
    assert SUMMARY["progress_seq"] == ROW["progress_seq"]   # the records' summaries match the rows above
