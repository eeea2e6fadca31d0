"""analysis/grid_study.py pairs a grid profile's trials with the cpu grid's on identical scenes."""
import json

import pytest

from analysis import grid_study
from ssr.core.config import checkpoint_folder_of
from test_metrics import trial


def _rows(successes, profile, method="ssr_ccd", fold="row", tied=1, wall=2.0, seed_shift=0):
    """Index rows: trial t succeeds when successes[t]; 4 actions, 4 pair decisions, ``tied`` tied."""
    return [dict(trial(method, fold, [1, 2, 3, 4] if ok else [1, 2, 1, 2], ok, t),
                 seed=100 + t + seed_shift, policy_seed=0, profile=profile, pair_decisions=4,
                 tied_decisions=tied, wall_s=wall) for t, ok in enumerate(successes)]


def _write(folder, rows):
    folder.mkdir(parents=True)
    (folder / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return str(folder)


def test_pairs_across_profiles_with_ties_and_time(tmp_path, capsys):
    base = _write(tmp_path / "cpu", _rows([True, True, False, False], "cpu", tied=2, wall=2.0)
                  + _rows([True], "cpu", method="oracle"))
    grid = _write(tmp_path / "g", _rows([False, True, True, True, True], "grid96", tied=1, wall=6.0))
    assert grid_study.main([base, grid]) == 0
    out = capsys.readouterr().out.splitlines()
    # Only ssr_ccd is in both; trial 4 has no cpu partner. +2 (trials 2, 3) / -1 (trial 0).
    assert len(out) == 3
    row = out[2]
    assert row.startswith("| ssr_ccd | grid96 | ")
    assert "2 -> 3 of 4" in row and "| 4 | " in row and "(+2 / -1)" in row
    # Ties: 8 of 16 decisions on cpu, 4 of 16 on the grid; 2.0 / 4 vs 6.0 / 4 s per action.
    assert "| 50.0% -> 25.0% | 0.50 -> 1.50 |" in row


def test_other_scene_seeds_are_an_error(tmp_path, capsys):
    base = _write(tmp_path / "cpu", _rows([True, False], "cpu"))
    grid = _write(tmp_path / "g", _rows([True, False], "grid96", seed_shift=7))
    assert grid_study.main([base, grid]) == 2
    assert "another scene seed" in capsys.readouterr().err


def test_a_folder_of_two_profiles_is_refused(tmp_path, capsys):
    base = _write(tmp_path / "cpu", _rows([True], "cpu") + _rows([True], "grid96", fold="stack"))
    grid = _write(tmp_path / "g", _rows([True], "grid96"))
    assert grid_study.main([base, grid]) == 2
    assert "one profile" in capsys.readouterr().err


def test_no_shared_scene_is_an_error(tmp_path, capsys):
    base = _write(tmp_path / "cpu", _rows([True], "cpu", method="oracle"))
    grid = _write(tmp_path / "g", _rows([True], "grid96"))
    assert grid_study.main([base, grid]) == 2
    assert "no method" in capsys.readouterr().err


def test_training_speed_from_sidecars(tmp_path, capsys):
    """Speeds are read from each profile's checkpoint folder: cpu's yaml points it elsewhere."""
    root = tmp_path / "checkpoints"
    cpu = checkpoint_folder_of("cpu")
    for profile, walls in ((cpu, (4000.0, 5000.0, 6000.0)), ("grid96", (10000.0,))):
        (root / profile).mkdir(parents=True)
        for i, wall in enumerate(walls):
            side = {"kind": "spotq", "actions": 20000, "wall_time_s": wall}
            (root / profile / f"spotq-{('stack', 'row', 'unstack')[i]}-s0.json").write_text(json.dumps(side))
    (root / cpu / "transporter-row-s0.json").write_text(json.dumps({"method": "transporter", "s_per_step": 0.5}))
    (root / cpu / "spotq-row-ft-stack-s0.json").write_text(json.dumps({"kind": "spotq-finetune"}))  # a fine-tuning
    assert grid_study.training_speed(root, cpu) == {"spotq actions/s": (4.0, 3), "transporter s/step": (0.5, 1)}
    base = _write(tmp_path / "cpu", _rows([True], "cpu"))
    grid = _write(tmp_path / "g", _rows([True], "grid96"))
    assert grid_study.main([base, grid, "--checkpoints", str(root)]) == 0
    out = capsys.readouterr().out
    assert "| cpu | 4.00 (3) | 0.50 (1) |" in out and "| grid96 | 2.00 (1) | no sidecar |" in out


def test_corrupt_sidecar_is_named(tmp_path):
    (tmp_path / "cpu").mkdir()
    (tmp_path / "cpu" / "spotq-row-s0.json").write_text('{"actions": 20000')
    with pytest.raises(grid_study.GridStudyError, match="spotq-row-s0.json"):
        grid_study.training_speed(tmp_path, "cpu")
