"""analysis/waterfall.py on hand-built switch runs: the walk from the paper's success to ours."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from analysis import paper, tables, waterfall as W
from test_metrics import trial


def _index(folder: Path, successes: list[bool], method: str = "ssr_ccd", fold: str = "row",
           seed: int = 0) -> Path:
    """A sweep folder with only an index.jsonl: trial t of ``fold`` succeeds as successes[t]."""
    folder.mkdir(parents=True, exist_ok=True)
    rows = [dict(trial(method, fold, [1, 2, 3, 4] if ok else [1, 2, 1, 2], ok, t),
                 policy_seed=seed, profile="cpu") for t, ok in enumerate(successes)]
    with (folder / "index.jsonl").open("a") as f:
        f.write("".join(json.dumps(r) + "\n" for r in rows))
    return folder


MANIFEST = """\
profile: cpu
methods: [ssr_ccd, ssr_l2cd]
null_runs:
  default: rerun
steps:
  - name: original code choice
    why: ours here, the original's there
    base: default
    switch: flip_a
    paper: switch
  - name: old protocol rule
    base: default
    switch: flip_b
    paper: base
  - name: grid
    base: default
    switch: grid_224
    paper: switch
    note: needs retrained policies
  - name: quoted one
    base: default
    switch: gone
    paper: switch
    methods: [ssr_ccd]
    quoted:
      ssr_ccd: "115 -> 89 of 200"
  - name: robot
    paper: switch
notes:
  - "masks: the same as the original"
"""


def _runs(root: Path) -> Path:
    """default: 10 of 20; flip_a (the original's setting): 6 of 20, flip_b (ours): 8 of 20."""
    base = [t < 10 for t in range(20)]
    _index(root / "default", base)
    _index(root / "flip_a", [t < 6 for t in range(20)])          # 4 default-only
    _index(root / "flip_b", [t < 7 or t == 15 for t in range(20)])  # 3 default-only, 1 switch-only
    path = root / "waterfall.yaml"
    path.write_text(MANIFEST)
    return path


def test_steps_and_remainder_walk_from_the_paper_to_ours(tmp_path) -> None:
    man = W.load_manifest(_runs(tmp_path))
    (ccd, l2cd) = W.build(man, {"ssr_ccd": (0.60, 3), "ssr_l2cd": (0.40, 3)})
    assert (ccd.paper, ccd.ours) == pytest.approx((36.0, 60.0))
    steps = {r.step.name: r for r in ccd.steps}
    # paper: switch -> the base run is ours: +4 of 20 = +20 pp for our setting.
    a = steps["original code choice"]
    assert (a.status, a.pairs, a.ours_only, a.paper_only) == (W.MEASURED, 20, 4, 0)
    assert a.bar == pytest.approx(20.0) and a.low <= a.bar <= a.high and a.high <= 20.0 + 1e-9
    # paper: base -> the switched run is ours: 8 vs 10 of 20 = -10 pp.
    b = steps["old protocol rule"]
    assert (b.ours_only, b.paper_only, b.bar) == (1, 3, pytest.approx(-10.0))
    assert b.low < 0 < b.high and b.p == pytest.approx(0.625)
    assert steps["grid"].status == W.NOT_MEASURED and math.isnan(steps["grid"].bar)
    assert steps["quoted one"].status == W.QUOTED and steps["quoted one"].quote == "115 -> 89 of 200"
    assert steps["robot"].status == W.NO_SWITCH
    # The steps and the remainder add up to ours - paper.
    assert ccd.explained == pytest.approx(10.0)
    assert ccd.paper + ccd.explained + ccd.remainder == pytest.approx(ccd.ours)
    assert ccd.remainder == pytest.approx(60.0 - 36.0 - 10.0)
    # ssr_l2cd: no runs hold its trials, so nothing is measured; the quoted step is not its own.
    assert [r.status for r in l2cd.steps] == [W.NOT_MEASURED, W.NOT_MEASURED, W.NOT_MEASURED,
                                              W.NO_SWITCH]
    assert not l2cd.drawn and l2cd.remainder == pytest.approx(40.0 - 100 * paper.table4_values(
        "ssr_l2cd")["success_rate"])


def test_markdown_lists_every_step_and_the_noise_floor(tmp_path) -> None:
    path = _runs(tmp_path)
    man = W.load_manifest(path)
    md = W.markdown(W.build(man, {"ssr_ccd": (0.60, 3)}), man)
    for name in ("original code choice", "old protocol rule", "grid", "quoted one", "robot",
                 "unexplained"):
        assert f"| {name} |" in md
    assert "| +20.0 | [" in md and "| -10.0 | [" in md and "+14.0 |" in md
    assert "quoted, run not committed (README: 115 -> 89 of 200)" in md
    assert "needs retrained policies" in md and "masks: the same as the original" in md
    assert "Noise floor: default run again (rerun): not measured." in md
    assert "| not measured | 0.625 |" in md  # the null column of a measured step
    # The null run (default again) with one trial flipped: 1 discordant pair, beside each step.
    _index(tmp_path / "rerun", [t < 9 for t in range(20)])
    md = W.markdown(W.build(man, {"ssr_ccd": (0.60, 3)}), man)
    assert "| 1 of 20 |" in md and "Noise floor: default run again (rerun): 1 discordant pairs of 20." in md
    # a method none of whose steps is measured names no base's floor (only SSR-CCD ran "default")
    md = W.markdown(W.build(man, {"ssr_ccd": (0.60, 3), "ssr_l2cd": (0.40, 3)}), man)
    assert md.count("Noise floor: default run again") == 1 and "Noise floor: no step is measured." in md


def test_perturbation_runs_stand_beside_each_step(tmp_path) -> None:
    path = _runs(tmp_path)
    path.write_text(MANIFEST.replace("steps:\n", "perturbation_runs:\n  default: [shaken]\nsteps:\n", 1))
    man = W.load_manifest(path)
    assert man.perturbations == {"default": ("shaken",)}
    md = W.markdown(W.build(man, {"ssr_ccd": (0.60, 3)}), man)
    assert "| not measured | not measured | 0.625 |" in md  # no perturbation run committed yet
    # default won trials 0-9; shaken wins 3-12: 3 up (10, 11, 12), 3 down (0, 1, 2), net 0.
    _index(tmp_path / "shaken", [3 <= t < 13 for t in range(20)])
    (ccd,) = W.build(man, {"ssr_ccd": (0.60, 3)})
    (x,) = {r.step.name: r for r in ccd.steps}["old protocol rule"].perturbations
    assert (x.name, x.pairs, x.up, x.down, x.discordant, x.net) == ("shaken", 20, 3, 3, 6, 0.0)
    md = W.markdown([ccd], man)
    assert "| not measured | 6 of 20 (+0.0 pp) | 0.625 |" in md
    assert "Perturbation floor: shaken: 6 discordant pairs of 20 (+3 / -3, net +0.0 pp)." in md
    # One up more than down: +1 of 20 = +5 pp.
    (tmp_path / "shaken" / "index.jsonl").unlink()
    _index(tmp_path / "shaken", [3 <= t < 14 for t in range(20)])
    (ccd,) = W.build(man, {"ssr_ccd": (0.60, 3)})
    assert ccd.steps[0].perturbations[0].net == pytest.approx(5.0)
    assert ccd.steps[-1].perturbations == ()  # a step without runs has none


def test_written_by_tables_out_and_drawn_only_when_measured(tmp_path, capsys) -> None:
    path = _runs(tmp_path / "switches")
    ours = tmp_path / "ours"
    for task in ("stack", "row"):
        _index(ours, [t % 2 == 0 for t in range(10)], fold=task)
    out = tmp_path / "out"
    assert tables.main([str(ours), "--out", str(out), "--waterfall", str(path)]) == 0
    assert {"waterfall.md", "waterfall.png"} <= {p.name for p in out.iterdir()}
    assert "ours 50.0%" in (out / "waterfall.md").read_text()
    none = tmp_path / "none"
    assert tables.main([str(ours), "--out", str(none), "--waterfall", "none"]) == 0
    assert not list(none.glob("waterfall.*"))
    # Nothing measured (no switch folders): the markdown alone.
    (tmp_path / "bare").mkdir()
    (tmp_path / "bare" / "waterfall.yaml").write_text(MANIFEST)
    only = tmp_path / "only"
    assert tables.main([str(ours), "--out", str(only), "--waterfall",
                        str(tmp_path / "bare" / "waterfall.yaml")]) == 0
    assert (only / "waterfall.md").exists() and not (only / "waterfall.png").exists()
    capsys.readouterr()
    assert tables.main([str(ours), "--waterfall", str(tmp_path / "nope.yaml")]) == 2
    assert "no such file" in capsys.readouterr().err


@pytest.mark.parametrize("bad, why", [
    ("  - name: x\n    paper: both\n", "paper must be base or switch"),
    ("  - name: x\n    paper: base\n    swich: a\n", "unknown key"),
    ("  - name: x\n    paper: base\n    base: ../up\n    switch: a\n", "folder name"),
    ("  - name: x\n    paper: base\n    base: a\n", "both base and switch"),
    ("  - name: x\n    paper: base\nperturbation_runs:\n  a: b\n", "list of folders"),
    ("  - name: x\n    paper: base\nperturbation_runs:\n  a: [../b]\n", "folder name"),
])
def test_bad_manifests_say_what_is_wrong(tmp_path, bad: str, why: str) -> None:
    path = tmp_path / "waterfall.yaml"
    path.write_text("profile: cpu\nmethods: [ssr_ccd]\nsteps:\n" + bad)
    with pytest.raises(W.ManifestError, match=why):
        W.load_manifest(path)


def test_the_committed_manifest_loads_and_names_existing_runs() -> None:
    man = W.load_manifest()
    assert man.profile == "cpu" and "ssr_ccd" in man.methods
    measured = [s for s in man.steps if s.base and (man.root / s.switch / "index.jsonl").exists()]
    assert {s.switch for s in measured} >= {"uniform_release"}
    assert all((man.root / s.base / "index.jsonl").exists() for s in measured)
