"""analysis/commit_switch.py: only complete cells are copied, and nothing already committed is mixed."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from analysis import commit_switch as C


def _row(fold: str, trial: int, ok: bool = True, method: str = "ssr_ccd") -> dict:
    return {"method": method, "profile": "cpu", "env": "sim", "fold": fold, "policy_seed": 0,
            "trial": trial, "success": ok, "seed": 100000 + trial}


def _run(folder: Path, rows: list[dict]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return folder


def _lines(folder: Path) -> list[dict]:
    return [json.loads(x) for x in (folder / "index.jsonl").read_text().splitlines()]


def test_only_complete_cells_are_copied_in_order(tmp_path) -> None:
    rows = [_row("row", t) for t in (2, 0, 1, 3)]             # complete at trials=3 (3 is past it)
    rows += [_row("stack", t) for t in (0, 2)]                # trial 1 missing
    rows += [_row("row", t, method="oracle") for t in range(3)]
    run = _run(tmp_path / "run", rows)
    dest = tmp_path / "switches" / "x"
    copied, partial = C.commit(run, dest, trials=3, methods=["ssr_ccd"])
    assert copied == [("ssr_ccd", "cpu", "sim", "row", 0)]
    assert partial == {("ssr_ccd", "cpu", "sim", "stack", 0): 2}
    got = _lines(dest)
    assert [r["trial"] for r in got] == [0, 1, 2] and {r["fold"] for r in got} == {"row"}
    assert (dest / "index.jsonl").read_text().splitlines()[0] == json.dumps(got[0], sort_keys=True)
    # Run again: nothing new; then the oracle's cell is added after the rows already there.
    assert C.commit(run, dest, trials=3, methods=["ssr_ccd"])[0] == []
    assert C.commit(run, dest, trials=3)[0] == [("oracle", "cpu", "sim", "row", 0)]
    assert [r["method"] for r in _lines(dest)] == ["ssr_ccd"] * 3 + ["oracle"] * 3


def test_a_different_row_already_committed_is_an_error_and_nothing_is_written(tmp_path) -> None:
    dest = _run(tmp_path / "dest", [_row("row", 0, ok=False)])
    before = (dest / "index.jsonl").read_text()
    run = _run(tmp_path / "run", [_row("row", t) for t in range(2)] + [_row("stack", t) for t in range(2)])
    with pytest.raises(C.CommitError, match="already there with other content"):
        C.commit(run, dest, trials=2)
    assert (dest / "index.jsonl").read_text() == before


def test_bad_inputs_say_what_is_wrong(tmp_path, capsys) -> None:
    assert C.main([str(tmp_path / "nope"), str(tmp_path / "d")]) == 2
    assert "no index" in capsys.readouterr().err
    run = _run(tmp_path / "run", [_row("row", 0)])
    with (run / "index.jsonl").open("a") as f:
        f.write('{"method": "ssr_ccd", "tri')
    assert C.main([str(run), str(tmp_path / "d")]) == 2
    assert "truncated" in capsys.readouterr().err
    _run(run, [{"method": "ssr_ccd", "trial": 0}])
    with pytest.raises(C.CommitError, match="without"):
        C.commit(run, tmp_path / "d")
    _run(run, [_row("row", 0)])
    assert C.main([str(run), str(tmp_path / "d"), "--trials", "2"]) == 0
    out = capsys.readouterr().out
    assert "left out (incomplete, 1 of 2 trials)" in out and "nothing new" in out
    assert not (tmp_path / "d").exists()
