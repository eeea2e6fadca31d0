"""ssr.records.schema: the one per-trial row (TrialRow) and the one run layout (RunLayout)."""
from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path

import pytest

from ssr.records import JSON_SCHEMAS, ROW_FIELDS, RunLayout, TrialRow

ROW = TrialRow(method="oracle", fold="row", task="row", env="sim", trial=1, seed=101001, policy_seed=0,
               success=False, n_actions=2, ideal_actions=4, max_progress=3, progress_seq=[3, 2],
               had_reversal=True, train_steps=0, annotated_actions=0, initial_progress=3, end_reason="budget",
               redraws=0, tied_decisions=0, pair_decisions=0, profile="smoke", wall_s=0.5,
               path="oracle/row/s0/trial_001.mcap", fingerprint=None)


def test_row_fields_are_the_required_columns_in_summary_order():
    assert ROW_FIELDS == ("method", "fold", "task", "env", "trial", "seed", "success", "n_actions", "ideal_actions",
                          "max_progress", "progress_seq", "had_reversal", "train_steps", "annotated_actions")
    assert JSON_SCHEMAS["/summary"]["required"] == list(ROW_FIELDS)
    names = [f.name for f in fields(TrialRow)]
    assert [n for n in names if n in ROW_FIELDS] == list(ROW_FIELDS)


def test_to_dict_is_the_summary_as_the_sweep_writes_it():
    d = ROW.to_dict()
    assert list(d) == ["method", "fold", "task", "env", "trial", "seed", "policy_seed", "success", "n_actions",
                       "ideal_actions", "max_progress", "progress_seq", "had_reversal", "train_steps",
                       "annotated_actions", "initial_progress", "end_reason", "redraws", "tied_decisions",
                       "pair_decisions", "profile", "wall_s", "path", "fingerprint", "config"]
    assert d["progress_seq"] is ROW.progress_seq and json.loads(json.dumps(d)) == d


@pytest.mark.parametrize("layout, rel", [
    (RunLayout("oracle", "row", 0, "sim", 3), "oracle/row/s0/trial_003.mcap"),
    (RunLayout("spot_q", "row", 2, "shifted", 3), "spot_q/row/s2/shifted/trial_003.mcap"),
    (RunLayout("m", "f", 0, "sim", 1234), "m/f/s0/trial_1234.mcap"),
])
def test_layout_paths_round_trip(layout, rel):
    assert layout.rel == Path(rel) and layout.path("OUT") == Path("OUT") / rel
    assert RunLayout.parse(rel) == layout and RunLayout.seed_of(rel) == layout.policy_seed


@pytest.mark.parametrize("rel", ["oracle/row/trial_003.mcap", "oracle/row/s0/sim/trial_003.mcap",
                                 "oracle/row/s0/trial_003.recovered.mcap", "oracle/row/sx/trial_003.mcap",
                                 ".damaged/row/s0/trial_003.mcap", "oracle/row/s0/.x/trial_003.mcap",
                                 "a/oracle/row/s0/x/trial_003.mcap", ""])
def test_parse_rejects_what_the_layout_never_writes(rel):
    with pytest.raises(ValueError, match="is not a record path"):
        RunLayout.parse(rel)


def test_records_are_trial_digits_outside_hidden_folders(tmp_path):
    for rel in ("m/f/s0/trial_000.mcap", "m/f/s1/shifted/trial_001.mcap", "m/f/trial_002.mcap",
                "m/f/s0/trial_003.recovered.mcap", "m/f/s0/trial_004.mcap.tmp", "m/f/s0/trial_x.mcap",
                ".damaged/m/f/s0/trial_005.mcap", "m/.hydra/trial_006.mcap"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(b"")
    (tmp_path / "m/f/s0/trial_007.mcap").symlink_to(tmp_path / "gone")   # kept: a sweep quarantines it
    (tmp_path / "m/f/s0/trial_008.mcap").mkdir()
    found = [p.relative_to(tmp_path).as_posix() for p in RunLayout.find(tmp_path)]
    assert found == ["m/f/s0/trial_000.mcap", "m/f/s0/trial_007.mcap", "m/f/s1/shifted/trial_001.mcap",
                     "m/f/trial_002.mcap"]


def test_seed_of_is_the_innermost_seed_folder():
    assert RunLayout.seed_of("runs/s9/m/f/s2/shifted/trial_000.mcap") == 2
    assert RunLayout.seed_of(Path("/abs/m/f/trial_000.mcap")) is None
    assert RunLayout.seed_of("m/f/s3") is None   # the file's own name is not a folder


def test_trial_of_reads_the_file_name_only():
    assert RunLayout.trial_of("m/f/s0/trial_007.mcap") == 7 and RunLayout.trial_of("trial_12.mcap") == 12
    assert RunLayout.trial_of("m/f/s0/trial_007.recovered.mcap") is None and RunLayout.trial_of("m/trial_") is None


def test_read_index_keeps_rows_and_names_each_bad_line(tmp_path):
    from ssr.records import read_index

    path = tmp_path / "index.jsonl"
    path.write_text('{"path": "a", "trial": 0}\n\n[1, 2]\n{"trial": 1}\n{"path": "b", "trial": 2}\n{"path": "c", "tr')
    rows, bad = read_index(path, require=("path",))
    assert [r["path"] for r in rows] == ["a", "b"]
    assert bad == [f"{path}:3: a JSON list, not a trial row", f"{path}:4: a trial row without ['path']",
                   f"{path}:6: not a JSON line (Unterminated string starting at)"]
    assert len(read_index(path)[0]) == 3   # nothing required: any JSON object is a row
    with pytest.raises(FileNotFoundError):
        read_index(tmp_path / "none.jsonl")
