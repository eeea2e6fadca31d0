"""analysis/switches.py pairs a switched run with the default run on identical scenes."""
import pandas as pd
import pytest

from analysis.switches import paired_effect


def _rows(successes, fold="row", method="ssr_ccd", profile="cpu"):
    return pd.DataFrame({"method": method, "fold": fold, "env": "sim", "policy_seed": 0, "profile": profile,
                         "trial": range(len(successes)), "success": successes})


def test_pairs_on_scene_and_counts_discordant_trials():
    base = pd.concat([_rows([True, True, False, False]), _rows([True], method="spot_q")])
    switched = _rows([True, False, False, True, True])          # trial 4 has no default partner
    eff = paired_effect(base, switched, "ssr_ccd")
    assert eff["pairs"] == 4 and eff["tasks"] == {"row": (4, 2, 2)}
    b01, b10, p = eff["mcnemar"]
    assert (b01, b10) == (1, 1) and p == pytest.approx(1.0)
    # The same trial indices of another profile are other scenes: never paired.
    assert paired_effect(base, _rows([True] * 4, profile="smoke"), "ssr_ccd")["pairs"] == 0


def _write(folder, successes, fold="row"):
    """A sweep folder holding only its index.jsonl (as results/switches/<name>/ does)."""
    import json

    from test_metrics import trial
    folder.mkdir(parents=True)
    rows = [dict(trial("ssr_ccd", fold, [1, 2, 3, 4] if ok else [1, 2, 1, 2], ok, t),
                 policy_seed=0, profile="cpu") for t, ok in enumerate(successes)]
    (folder / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return folder


def test_null_run_column_and_line(tmp_path, capsys):
    from analysis import switches
    base = _write(tmp_path / "base", [True, True, False, False, True, False])
    switch = _write(tmp_path / "flip", [False, True, True, True, True, False])   # +2 / -1
    null = _write(tmp_path / "null", [True, False, False, False, True, False])   # +0 / -1
    assert switches.main([str(base), str(switch)]) == 0
    plain = capsys.readouterr().out
    assert "discordant" not in plain and "| flip |" in plain and "(+2 / -1) |" in plain
    assert switches.main([str(base), str(switch), "--null", str(null)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].endswith("| McNemar p (pooled) | discordant (switch / null) |")
    assert out[2].endswith("(+2 / -1) | 3 / 1 |")
    assert out[-1].startswith("null run null: 1 discordant pairs of 6 (+0 / -1")
    # A null run on other scenes (another profile) pairs with nothing: one line, exit 2.
    other = _write(tmp_path / "other", [True])
    (other / "index.jsonl").write_text((other / "index.jsonl").read_text().replace('"cpu"', '"smoke"'))
    assert switches.main([str(base), str(switch), "--null", str(other)]) == 2
    assert "has no ssr_ccd trial on a scene" in capsys.readouterr().err


def test_a_folder_without_the_method_s_trials_is_one_line(tmp_path, capsys):
    """A missing base (a switch folder not committed or not run yet) or another method's folder:
    one error line and exit 2, never a traceback or an empty table."""
    from analysis import switches
    base = _write(tmp_path / "base", [True, False])
    for argv in ([str(tmp_path / "nowhere"), str(base)], [str(base), str(tmp_path / "nowhere")],
                 [str(base), str(base), "--method", "spot_q"]):
        assert switches.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith("error: ") and "holds no" in err[-1] and not capsys.readouterr().out
