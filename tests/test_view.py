"""ssr.viz.rerun and ssr.viz.fig5: the Fig. 5 view of hand-built decisions, read back from the .rrd with
rerun.chunk.RrdReader; run folders, filters, bad input, the live logger."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ssr import records as R
from ssr.viz import fig5

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from ssr.viz import rerun as view  # noqa: E402

PX = 16                       # Layout.for_px(16): gap 2, live frame at x = 18
ROW = {k: 0 for k in R.ROW_FIELDS}
# a_d (row 2, col 3) -> centre (3.5, 2.5); a_l (10, 5) -> (5.5 + 18, 10.5); a_rematch (2, 6) -> (6.5, 2.5)
PAIR_A = {"policy": "stack", "demo": 0, "a_d_px": [2, 3], "a_l_px": [10, 5], "a_rematch_px": [2, 6],
          "l2cd": 1.25, "ccd": 0.021, "delta": 0.021}
# a zero-length CCD: a_rematch == a_d (row 12, col 12) -> (12.5, 12.5); a_l (0, 15) -> (15.5 + 18, 0.5)
PAIR_B = {"policy": "unstack", "demo": 1, "a_d_px": [12, 12], "a_l_px": [0, 15], "a_rematch_px": [12, 12],
          "l2cd": 2.5, "ccd": 0.0, "delta": 0.0}


def decision(chosen: int = 1, rng=None) -> dict:
    rng = rng or np.random.default_rng(0)
    return {"pairs": [{**p, "demo_color": rng.integers(0, 256, (PX, PX, 3), dtype=np.uint8)} for p in (PAIR_A, PAIR_B)],
            "chosen": chosen}


def write(path: Path, trial_id: int, n_steps: int = 3, success: bool = False, method: str = "ssr_ccd",
          fold: str = "row", chunk_size: int = 1 << 20, observers=None) -> None:
    """A trial whose every step has the hand-built decision (pair 1 chosen, except step 1: pair 0)."""
    rng = np.random.default_rng(trial_id)
    meta = {"trial": {"method": method, "fold": fold, "env": "sim", "trial": trial_id, "seed": 5},
            "config": {"profile": {"world": {"n_rotations": 4, "block_size_m": 0.05}}}}
    with R.TrialWriter(path, meta, chunk_size=chunk_size, observers=observers) as w:
        for s in range(n_steps):
            w.log_observation(s, rng.integers(0, 256, (PX, PX, 3), dtype=np.uint8),
                              rng.random((PX, PX), dtype=np.float32) * 0.1)
            w.log_decision(s, decision(chosen=0 if s == 1 else 1, rng=rng))
            w.log_step(s, {"action": {"primitive": "grasp", "rot": 1, "row": 4, "col": 8}, "primitive": "grasp",
                           "progress_before": 1, "progress_after": 1 + s % 2, "reversal": s == 2})
        w.log_observation(n_steps, rng.integers(0, 256, (PX, PX, 3), dtype=np.uint8), np.zeros((PX, PX), np.float32))
        w.log_summary({**ROW, "method": method, "fold": fold, "env": "sim", "trial": trial_id, "success": success})


def chunks_by_entity(rrd: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    for ch in RrdReader(rrd).stream().to_chunks():
        out.setdefault(str(ch.entity_path), []).append(ch.to_record_batch().to_pydict())
    return out


def column(batches: list[dict], name: str) -> dict:
    """{step: value} of a component column over the chunks of one entity."""
    return {step: v for b in batches if name in b for step, v in zip(b["step"], b[name])}


# ------------------------------------------------------------------------------ geometry


def test_pair_marks_hand_computed():
    lay = fig5.Layout.for_px(PX)
    assert (lay.gap, lay.live_x0, lay.size) == (2, 18, (34, 16))
    m = fig5.pair_marks(PAIR_A, lay, chosen=True)
    assert m.a_d.tolist() == [3.5, 2.5] and m.a_l.tolist() == [23.5, 10.5] and m.a_rematch.tolist() == [6.5, 2.5]
    assert [v.tolist() for v in m.match] == [[3.5, 2.5], [20.0, 8.0]]            # a_d -> a_l
    assert [v.tolist() for v in m.rematch] == [[23.5, 10.5], [-17.0, -8.0]]      # a_l -> a_rematch
    assert m.ccd_segment.tolist() == [[3.5, 2.5], [6.5, 2.5]] and m.ccd_ring is None
    assert m.ccd_text == "CCD 0.021 m" and m.score_text == "CCD 0.021 m, L2CD 1.25"
    z = fig5.pair_marks(PAIR_B, lay)
    assert z.ccd_segment is None and z.ccd_ring.shape == (fig5.RING_POINTS + 1, 2)
    assert np.allclose(np.hypot(*(z.ccd_ring - [12.5, 12.5]).T), fig5.RING_PX)   # a ring around a_d, not a dot
    assert np.allclose(z.ccd_ring[0], z.ccd_ring[-1]) and z.ccd_text == "CCD 0.000 m"
    assert [v.tolist() for v in z.rematch] == [[33.5, 0.5], [-21.0, 12.0]]
    l2 = fig5.pair_marks({**PAIR_A, "a_rematch_px": None, "ccd": None, "delta": 1.25}, lay)
    assert l2.rematch is None and l2.ccd_segment is None and l2.ccd_ring is None


def test_ranks_follow_the_selection_rule():
    pairs = [{"delta": 0.2}, {"delta": 0.0}, {"delta": None}, {"delta": 0.0}]
    assert fig5.ranks(pairs) == [3, 1, None, 2]   # ties: the earlier pair first


def test_action_jaw_along_the_yaw():
    c, jaw = fig5.action_jaw({"row": 4, "col": 8, "rot": 1}, 4, 6.0)   # rot 1 of 4: 90 degrees, along +y (down)
    assert c.tolist() == [8.5, 4.5] and np.allclose(jaw, [[8.5, 1.5], [8.5, 7.5]])
    assert fig5.action_jaw({"row": 4, "col": 8, "rot": 1}, None, 6.0)[1] is None


# ------------------------------------------------------------------------------ Rerun


def test_fig5_entities_and_arrow_endpoints(tmp_path):
    a = tmp_path / "trial_007.mcap"
    write(a, 7)
    ents = chunks_by_entity(view.convert([a], tmp_path / "out.rrd"))
    P = "/ssr_ccd/row/trial_007"
    fig = {e for e in ents if e.startswith(f"{P}/fig5/")}
    assert {f"{P}/fig5/{k}" for k in ("demo/image", "live", "live/image", "a_d", "a_l", "match", "rematch", "ccd",
                                      "caption", "frame")} <= fig
    assert column(ents[f"{P}/fig5/live"], "Transform3D:translation")[0] == [[18.0, 0.0, 0.0]]
    def ends(entity, step):
        """(start, end) of a bowed arrow's curve at a step, and its head's tip."""
        curve = np.array(column(ents[entity], "LineStrips2D:strips")[step][0])
        head = ents[f"{entity}/head"]
        tip = np.add(column(head, "Arrows2D:origins")[step][0], column(head, "Arrows2D:vectors")[step][0])
        assert np.allclose(tip, curve[-1])
        return curve[0].tolist(), curve[-1].tolist(), curve[len(curve) // 2]
    # steps 0 and 2 chose pair B (CCD 0), step 1 pair A; the end points are exact
    assert ends(f"{P}/fig5/match", 0)[:2] == ([12.5, 12.5], [33.5, 0.5])
    assert ends(f"{P}/fig5/match", 1)[:2] == ([3.5, 2.5], [23.5, 10.5])
    assert ends(f"{P}/fig5/rematch", 1)[:2] == ([23.5, 10.5], [6.5, 2.5])
    assert ends(f"{P}/fig5/rematch", 2)[:2] == ([33.5, 0.5], [12.5, 12.5])
    # CCD 0: the rematch runs back along the match; bowed to their own left they stay apart
    gap = np.hypot(*(ends(f"{P}/fig5/match", 0)[2] - ends(f"{P}/fig5/rematch", 0)[2]))
    assert gap > 0.1 * np.hypot(21.0, -12.0)
    labels = [column(ents[f"{P}/fig5/{k}/label"], "Points2D:positions")[0][0] for k in ("match", "rematch")]
    assert np.hypot(*np.subtract(*labels)) > 0.3 * np.hypot(21.0, -12.0)   # the labels no longer collide
    strips = column(ents[f"{P}/fig5/ccd"], "LineStrips2D:strips")
    assert strips[1] == [[[3.5, 2.5], [6.5, 2.5]]]
    ring = np.array(strips[0][0])
    assert len(ring) == fig5.RING_POINTS + 1 and np.allclose(np.hypot(*(ring - [12.5, 12.5]).T), fig5.RING_PX)
    captions = column(ents[f"{P}/fig5/caption"], "Points2D:labels")
    assert captions[0][0] == "CCD 0.000 m" and captions[1][0] == "CCD 0.021 m"
    assert captions[1][1] == "chosen stack/demo0: CCD 0.021 m, L2CD 1.25, #2"
    a_d = column(ents[f"{P}/fig5/a_d"], "Points2D:positions")
    assert a_d[1] == [[3.5, 2.5]] and a_d[0] == [[12.5, 12.5]]
    # the grid beneath: every pair at every step, each with its score
    for k, pair in enumerate((PAIR_A, PAIR_B)):
        o = column(ents[f"{P}/pairs/{k}/match"], "LineStrips2D:strips")
        assert sorted(o) == [0, 1, 2] and o[0][0][0] == [pair["a_d_px"][1] + 0.5, pair["a_d_px"][0] + 0.5]
        labels = column(ents[f"{P}/pairs/{k}/caption"], "Points2D:labels")
        assert labels[1] == [f"{pair['policy']}/demo{pair['demo']}: CCD {pair['ccd']:.3f} m, L2CD {pair['l2cd']:.3g}, "
                             f"#{2 - k}{' (chosen)' if k == 0 else ''}"]
    demo = column(ents[f"{P}/fig5/demo/image"], "Image:buffer")
    rec = R.read_trial(a)
    assert bytes(demo[1][0]) == rec.images["/pairs/0/demo_color"][1].tobytes()      # step 1: pair 0's demo
    assert bytes(demo[0][0]) == rec.images["/pairs/1/demo_color"][0].tobytes()
    jaw = column(ents[f"{P}/live/action/jaw"], "LineStrips2D:strips")
    assert np.allclose(jaw[0], [[[8.5, 4.5 - 0.05 / (0.448 / PX) / 2], [8.5, 4.5 + 0.05 / (0.448 / PX) / 2]]],
                       atol=1e-5)
    assert {f"{P}/height/depth", f"{P}/live/color", f"{P}/metrics/progress", f"{P}/metrics/ccd", f"{P}/log",
            f"{P}/metadata"} <= set(ents)
    ccd = column(ents[f"{P}/metrics/ccd"], "Scalars:scalars")
    assert ccd == {0: [0.0], 1: [0.021], 2: [0.0]}


def test_blueprint_one_tab_per_trial(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write(a, 0)
    write(b, 0)  # the same trial id: the second prefix gets its file index
    trials = view.load([a, b])
    assert view.prefixes(trials) == ["/ssr_ccd/row/trial_000_0", "/ssr_ccd/row/trial_000_1"]
    bp = view.blueprint([("/x/row/trial_000", 2, True), ("/x/row/trial_001", 0, False)])
    top = bp.root_container
    assert isinstance(top, rr.blueprint.Tabs) and len(top.contents) == 2
    first, second = top.contents
    assert [type(c).__name__ for c in first.contents] == ["Horizontal", "Grid", "Horizontal"]
    assert len(first.contents[1].contents) == 2
    assert [type(c).__name__ for c in first.contents[0].contents] == ["Spatial2DView", "Vertical", "Spatial3DView"]
    assert [type(c).__name__ for c in second.contents] == ["Horizontal", "Horizontal"]
    reader = RrdReader(view.convert([a, b], tmp_path / "ab.rrd"))
    (store,) = reader.blueprints()
    assert store.application_id == view.APP_ID
    origins = {o for ch in reader.stream(store=store).to_chunks()
               for o in sum(ch.to_record_batch().to_pydict().get("ViewBlueprint:space_origin", []), [])}
    assert {"/ssr_ccd/row/trial_000_0/fig5", "/ssr_ccd/row/trial_000_1/pairs/1", "/ssr_ccd/row/trial_000_0/live",
            "/ssr_ccd/row/trial_000_1/height", "/ssr_ccd/row/trial_000_0/metrics"} <= origins


def test_convert_recovers_truncated_file_with_warning(tmp_path):
    a = tmp_path / "t.mcap"
    write(a, 1, n_steps=4, chunk_size=1500)
    cut = tmp_path / "cut.mcap"
    data = a.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.warns(UserWarning, match="truncated"):
        rrd = view.convert([cut], tmp_path / "cut.rrd")
    n_recovered = len(R.recover_trial(cut).images["/live/color"])
    assert 0 < n_recovered < 5
    assert len(column(chunks_by_entity(rrd)["/ssr_ccd/row/trial_001/live/color"], "Image:buffer")) == n_recovered


# ------------------------------------------------------------------------------ runs, CLI


@pytest.fixture
def runs(tmp_path) -> Path:
    out = tmp_path / "runs"
    write(out / "ssr_ccd" / "row" / "trial_000.mcap", 0, n_steps=1, success=False)
    write(out / "ssr_ccd" / "row" / "trial_001.mcap", 1, n_steps=1, success=True)
    write(out / "ssr_ccd" / "stack" / "trial_000.mcap", 0, n_steps=1, fold="stack")
    write(out / "ssr_l2cd" / "row" / "s1" / "trial_000.mcap", 0, n_steps=1, method="ssr_l2cd")
    (out / "index.jsonl").write_text("{}\n")
    return out


def test_select_filters_runs(runs):
    names = lambda ps: sorted(str(p.relative_to(runs)) for p in ps)  # noqa: E731
    assert len(view.find_records([runs])) == 4
    assert names(view.select([runs], method="ssr_ccd", fold="row", failed=True)) == ["ssr_ccd/row/trial_000.mcap"]
    assert names(view.select([runs], method="ssr_ccd", failed=False)) == ["ssr_ccd/row/trial_001.mcap"]
    assert names(view.select([runs], seed=1)) == ["ssr_l2cd/row/s1/trial_000.mcap"]
    assert names(view.select([runs], fold="row", trial=0)) == ["ssr_ccd/row/trial_000.mcap",
                                                                "ssr_l2cd/row/s1/trial_000.mcap"]
    assert view.trial_prefix(view.load([runs / "ssr_l2cd/row/s1/trial_000.mcap"])[0]) == "/ssr_l2cd/row/s1/trial_000"


def test_cli_save_matching_trials(runs, tmp_path, capsys):
    out = tmp_path / "new" / "folder" / "f.rrd"   # made if missing, as --video does
    assert view.main([str(runs), "--method", "ssr_ccd", "--fold", "row", "--failed", "--save", str(out)]) == 0
    roots = {"/".join(e.split("/")[:4]) for e in chunks_by_entity(out) if e.startswith("/ssr")}
    assert roots == {"/ssr_ccd/row/trial_000"}


@pytest.mark.parametrize("case", ["missing", "not_mcap", "no_match", "empty_dir"])
def test_cli_bad_input_one_line_no_rrd(runs, tmp_path, capsys, case):
    out = tmp_path / "bad.rrd"
    args = {"missing": [str(tmp_path / "nope")], "not_mcap": [str(runs / "index.jsonl")],
            "no_match": [str(runs), "--method", "transporter"], "empty_dir": [str(tmp_path / "empty")]}[case]
    (tmp_path / "empty").mkdir(exist_ok=True)
    assert view.main([*args, "--save", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    want = {"missing": "no such file or folder", "not_mcap": "not an MCAP file",
            "no_match": "none of the 4 trial records", "empty_dir": "no trial records"}[case]
    assert len(err) == 1 and err[0].startswith("ssr.view: ") and want in err[0]
    assert not out.exists()


def test_no_match_says_what_was_asked_and_why(runs):
    """The README's old example: the committed example records are both successes."""
    with pytest.raises(view.ViewError) as e:
        view.select([Path(__file__).resolve().parent.parent / "results/cpu"], method="ssr_ccd", fold="row", failed=True)
    assert str(e.value).endswith(" match --method ssr_ccd --fold row --failed "
                                 "(without --failed: 1 match, all successes)")
    with pytest.raises(view.ViewError) as e:
        view.select([runs], method="ssr_ccd", fold="stack", failed=False)
    assert str(e.value) == (f"none of the 4 trial records under {runs} match --method ssr_ccd --fold stack --succeeded "
                            "(without --succeeded: 1 match, all failed or unfinished)")
    with pytest.raises(view.ViewError) as e:
        view.select([runs], method="transporter")
    assert str(e.value) == f"none of the 4 trial records under {runs} match --method transporter"


# ------------------------------------------------------------------------------ the viewer


def _fake_exe(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("#!/bin/sh\n")
    path.chmod(0o755)
    return path


def test_viewer_is_found_beside_the_interpreter_without_path(tmp_path, monkeypatch):
    """``.venv/bin/python -m ssr.view`` without an activated venv: .venv/bin/rerun, not PATH's."""
    rerun = _fake_exe(tmp_path / "venv/bin/rerun")
    _fake_exe(tmp_path / "elsewhere/rerun")
    monkeypatch.setattr(view.sys, "executable", str(tmp_path / "venv/bin/python"))
    monkeypatch.setenv("PATH", str(tmp_path / "elsewhere"))
    assert view.viewer_executable() == str(rerun)
    rerun.unlink()
    assert view.viewer_executable() == str(tmp_path / "elsewhere/rerun")        # then PATH


def test_this_venv_viewer_is_found_with_an_empty_path(monkeypatch):
    beside = Path(view.sys.executable).parent / "rerun"
    if not beside.exists():
        pytest.skip(f"no rerun beside {view.sys.executable}")
    monkeypatch.setenv("PATH", "")
    assert view.viewer_executable() == str(beside)


def _no_spawn(*a, **k):
    raise AssertionError("no viewer may be spawned here")


def test_no_viewer_is_one_line(runs, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(view.sys, "executable", str(tmp_path / "bare/python"))
    monkeypatch.setenv("PATH", str(tmp_path / "nothing"))
    monkeypatch.setitem(view.sys.modules, "rerun_cli", None)     # import rerun_cli raises ImportError
    monkeypatch.setattr(view.rr, "spawn", _no_spawn)
    assert view.viewer_executable() is None
    assert view.main([str(runs / "ssr_ccd/row/trial_000.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ssr.view: no Rerun viewer found")
    assert "pip install rerun-sdk==" in err[0]


def test_no_display_is_one_line(runs, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(view, "viewer_executable", lambda: str(_fake_exe(tmp_path / "bin/rerun")))
    monkeypatch.setattr(view.sys, "platform", "linux")
    for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setattr(view, "_listening", lambda port: False)
    monkeypatch.setattr(view.rr, "spawn", _no_spawn)
    assert view.main([str(runs / "ssr_ccd/row/trial_000.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ssr.view: no display") and "--save OUT.rrd" in err[0]


# ------------------------------------------------------------------------------ live


def test_live_logger_streams_what_convert_draws(tmp_path):
    live = view.live_logger(save_dir=tmp_path / "live")
    write(tmp_path / "trial_004.mcap", 4, observers=[live])
    (rrd,) = live.saved
    assert rrd == tmp_path / "live" / "ssr_ccd-row-trial_004.rrd"
    got, want = chunks_by_entity(rrd), chunks_by_entity(view.convert([tmp_path / "trial_004.mcap"], tmp_path / "o.rrd"))
    P = "/ssr_ccd/row/trial_004"
    for ent, comp in [("fig5/match", "Arrows2D:vectors"), ("fig5/rematch", "Arrows2D:origins"),
                      ("fig5/ccd", "LineStrips2D:strips"), ("pairs/1/caption", "Points2D:labels"),
                      ("live/action/jaw", "LineStrips2D:strips")]:
        assert column(got[f"{P}/{ent}"], comp) == column(want[f"{P}/{ent}"], comp), ent


def test_live_view_registers_for_every_writer(tmp_path):
    with view.live_view(save_dir=tmp_path / "live") as live:
        assert live in R.OBSERVERS
        write(tmp_path / "trial_002.mcap", 2, n_steps=1)
    assert live not in R.OBSERVERS and [p.name for p in live.saved] == ["ssr_ccd-row-trial_002.rrd"]
    write(tmp_path / "trial_003.mcap", 3, n_steps=1)
    assert len(live.saved) == 1
