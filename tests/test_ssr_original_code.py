"""The original code's handicaps as SSR switches (docs/original_code.md): copied demo history, the
missing unstack grasp ASE, the original_code bundle, the refused test-time backprop, the disk
cache keyed on the history rule, the fingerprints and the records. Tiny hand-built embedders and
demos on a 16 px, 2-rotation grid, as in tests/test_policy.py."""
from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest
import torch

from ssr import records as R
from ssr.core.geometry import resolution
from ssr.core.types import Action, Observation
from ssr.harness.fingerprint import fingerprint, trial_inputs
from ssr.methods import method_options
from ssr.methods.options import OptionsError
from ssr.methods.see_spot_run.options import original_code_settings, original_sigma_px
from ssr.methods.see_spot_run.policy import SSRPolicy, copied_history, embedder_task
from ssr.records.demos import DemoStep
from ssr.viz.fig5 import Layout, decision_marks, steps

torch.set_num_threads(1)

PX, R_ = 16, 2
STAMP = np.random.default_rng(1).integers(40, 255, size=(3, 3, 3)).astype(np.uint8)
LIVE, LIVE_BEFORE = (8, 11), (5, 5)
SSR_METHODS = ("ssr_ccd", "ssr_l2cd", "ssr_ccd_ft", "ssr_l2cd_ft")


def frame(block, before):
    """A black table with the textured 3x3 block at ``block``; the depth-history channels 1, 2 hold
    it at ``before`` (a frame with real history: its three channels differ)."""
    color = np.zeros((PX, PX, 3), np.uint8)
    depth = np.zeros((PX, PX, 3), np.float32)
    (r, c), (rb, cb) = block, before
    color[r - 1:r + 2, c - 1:c + 2] = STAMP
    depth[r - 1:r + 2, c - 1:c + 2, 0] = 0.05
    depth[rb - 1:rb + 2, cb - 1:cb + 2, 1:] = 0.05
    return color, depth


class HistPatch:
    """ASE = the 3x3 colour and depth neighbourhood (all three history channels), ``pos`` x column
    and a rotation feature. Keeps every depth it was given."""

    def __init__(self, name: str, sha256: str = "a" * 64, pos: float = 0.0):
        self.name, self.sha256, self.pos, self.depths = name, sha256, pos, []

    def embed(self, color, depth, primitive):
        self.depths.append(np.array(depth))
        c = np.pad(color / 255.0, ((1, 1), (1, 1), (0, 0)))
        h = np.pad(depth * 10.0, ((1, 1), (1, 1), (0, 0)))
        f = np.concatenate([a[i:i + PX, j:j + PX] for a in (c, h) for i in range(3) for j in range(3)], -1)
        cols = np.broadcast_to(np.arange(PX, dtype=np.float64)[None, :, None] * self.pos, (PX, PX, 1))
        out = np.stack([np.concatenate([f, cols, np.full((PX, PX, 1), 0.3 * r)], -1) for r in range(R_)])
        return torch.from_numpy(out.astype(np.float32))                      # (R, px, px, 65)


class Const(HistPatch):
    """The same ASE everywhere: every re-match is action 0."""

    def embed(self, color, depth, primitive):
        self.depths.append(np.array(depth))
        return torch.zeros(R_, PX, PX, 4)


Step = DemoStep   # a demo step as the demo files hold it


class Demo:
    def __init__(self, seed: int, block, before, grasp_rot: int, task: str = "row"):
        self.task, self.seed = task, seed
        color, depth = frame(block, before)
        self.steps = []
        for p in (1, 2, 3):
            self.steps.append(Step(color, depth, Action("grasp", grasp_rot, *block), p, p))
            self.steps.append(Step(color, depth, Action("place", 0, block[0], block[1] + 2), p, p + 1))

    def step_at(self, progress, primitive):
        for s in self.steps:
            if s.progress_before == progress and s.action.primitive == primitive:
                return s
        raise ValueError(f"demo seed {self.seed} has no {primitive} step at progress {progress}")


def masks(height, primitive, dil, px):
    return height > 0 if primitive == "grasp" else np.ones((px, px), bool)


def live(progress: int = 1, holding: bool = False) -> Observation:
    color, depth = frame(LIVE, LIVE_BEFORE)
    return Observation(color=color, depth=depth, progress=progress, holding=holding)


OBS = (live(), live(holding=True), live(progress=2), live(progress=3, holding=True))


def embedders():
    """Three embedders in pair order, as for the stack fold (row, unstack, vertical_square)."""
    return [Const("row", "c" * 64), HistPatch("unstack", "a" * 64), HistPatch("vertical_square", "b" * 64, pos=0.01)]


def make(mode="ccd", embs=None, **kw):
    demos = [Demo(11, (4, 4), (9, 2), 1), Demo(12, (10, 5), (3, 12), 0)]
    return SSRPolicy(embedders() if embs is None else embs, demos, mode, 0.03, R_, PX, mask_fn=masks, **kw)


def decisions(pol, obs=OBS):
    return [pol.act(o) for o in obs]


def same_decisions(a, b) -> bool:
    return all(x == y and dx["chosen_pair"] == dy["chosen_pair"] and np.array_equal(dx["C"], dy["C"])
               and dx["policies"] == dy["policies"] for (x, dx), (y, dy) in zip(a, b))


# ----------------------------------------------------------------------------- defaults
# Recorded with the code before the switches existed (same scenario): actions, chosen pairs, C.
TODAY = {
    "ccd": [(("grasp", 1, 8, 11), [1, 0], [0.039598, 0.039598, 0, 0, 0, 0]),
            (("place", 0, 8, 13), [1, 0], [0.201911, 0.341784, 0, 0, 0, 0])] * 2,
    "l2cd": [(("grasp", 0, 7, 10), [0, 0], [0, 0, 0, 0, 0.07, 0.06]),
             (("place", 0, 0, 0), [0, 0], [0, 0, 0, 0, 0.07, 0.06])] * 2,
}


@pytest.mark.parametrize("mode", ["ccd", "l2cd"])
def test_defaults_give_todays_decisions(mode):
    explicit = dict(original_code=False, demo_history="real", drop_unstack_grasp=False)
    for pol in (make(mode), make(mode, **explicit)):
        for (action, d), (want, pair, C) in zip(decisions(pol), TODAY[mode]):
            assert (action.primitive, action.rot, action.row, action.col) == want
            assert d["chosen_pair"] == pair and d["C"].ravel() == pytest.approx(C, abs=1e-6)
            assert d["policies"] == ["row", "unstack", "vertical_square"]
            assert set(d["options"]) == {"mode", "ccd_reference", "smooth_sigma_px", "literal", "place_dilation_m",
                                         "masks", "tie_break"}          # the record of today, key for key


# ----------------------------------------------------------------------------- demo_history
def test_copies_embeds_demo_frames_with_equal_history_channels_and_live_frames_with_real_history():
    embs = embedders()
    pol = make("l2cd", embs, demo_history="copies")
    _, d = pol.act(live())
    live_depth, demo_depths = embs[1].depths[0], embs[1].depths[1:]
    assert np.array_equal(live_depth, live().depth) and not np.array_equal(live_depth[..., 1], live_depth[..., 0])
    assert len(demo_depths) == 2
    for got, demo in zip(demo_depths, pol.demos):
        own = demo.step_at(1, "grasp").depth
        assert got.dtype == np.float32 and (got == got[..., :1]).all()        # the 3 channels are equal
        assert np.array_equal(got[..., 0], own[..., 0])                        # ... and are the current frame
    assert np.array_equal(copied_history(live().depth)[..., 2], live().depth[..., 0])
    # the history now disagrees with the live frame's: the exact match of the default is gone
    _, d_real = make("l2cd").act(live())
    assert (d_real["l2cd"][1] == 0).all() and (d["l2cd"][1] > 0).all()
    assert d["options"]["demo_history"] == "copies" and d["options"]["dropped_policies"] == []


# ----------------------------------------------------------------------------- drop_unstack_grasp
def test_drop_never_chooses_the_unstack_policy_for_a_grasp():
    default = decisions(make("ccd"))
    assert [d["policies"][d["chosen_pair"][0]] for _, d in default] == ["unstack"] * 4    # the best, by default
    embs = embedders()
    dropped = decisions(make("ccd", embs, drop_unstack_grasp=True))
    for (action, d), (_, d0) in zip(dropped, default):
        chosen = d["policies"][d["chosen_pair"][0]]
        if action.primitive == "grasp":
            assert chosen == "vertical_square" and d["policies"] == ["row", "vertical_square"]
            assert "unstack" not in {p["policy"] for p in d["pairs"]} and len(d["pairs"]) == 4
            assert d["C"].shape == (2, 2) and d["options"]["dropped_policies"] == ["unstack"]
            assert d["pairs"][d["chosen"]]["policy"] == chosen
        else:                                           # places keep every policy
            assert chosen == "unstack" and len(d["pairs"]) == 6 and d["options"]["dropped_policies"] == []
            assert np.array_equal(d["C"], d0["C"])
    assert len(embs[1].depths) == 2 * 3        # unstack: live + 2 demos, at the two place steps only


def no_unstack():
    """The unstack fold's kind of embedders: no unstack policy among them."""
    return [Const("row", "c" * 64), HistPatch("stack")]


@pytest.mark.parametrize("mode, embs", [("l2cd", embedders), ("ccd", no_unstack)])
def test_drop_is_a_noop_in_l2cd_and_where_no_policy_is_unstack(mode, embs):
    """L2CD: the original's L2 path kept the unstack grasp ASE. The unstack fold: nothing to drop."""
    assert same_decisions(decisions(make(mode, embs(), drop_unstack_grasp=True)), decisions(make(mode, embs())))


def test_drop_finds_the_unstack_policy_by_its_training_task_and_refuses_to_leave_none():
    ft = HistPatch("unstack-ft-row")
    named = HistPatch("mine")
    named.sidecar = {"task": "unstack"}
    assert embedder_task(ft) == embedder_task(named) == "unstack" and embedder_task(HistPatch("stack")) == "stack"
    _, d = make("ccd", [HistPatch("row"), ft], drop_unstack_grasp=True).act(live())
    assert d["policies"] == ["row"]
    with pytest.raises(ValueError, match="leaves no embedder for grasps"):
        make("ccd", [ft, named], drop_unstack_grasp=True)
    make("l2cd", [ft, named], drop_unstack_grasp=True)          # a no-op there


# ----------------------------------------------------------------------------- re-match rotations
def test_rematch_at_the_demo_actions_rotation_only():
    """The original searched the demo map back at a_d's rotation only: every re-match keeps a_d's rotation."""
    from ssr.methods.see_spot_run.correspond import same_rotation

    plane, R = 4, 3                                    # 2 x 2 pixels, 3 rotations: A = 12
    valid = np.ones((2, R * plane), dtype=bool)
    valid[0, 5] = False
    got = same_rotation(valid, np.array([6, 1]), plane)          # a_d in rotation 1 and rotation 0
    want = np.zeros_like(valid)
    want[0, 4:8], want[1, 0:4] = True, True
    want[0, 5] = False                                            # masked actions stay masked
    assert np.array_equal(got, want)
    for _, d in decisions(make("ccd", rematch_rotations="demo_action")):
        assert d["a_rematch"]["rot"] == d["a_d"]["rot"] and d["options"]["rematch_rotations"] == "demo_action"
    assert same_decisions(decisions(make("l2cd", rematch_rotations="demo_action")), decisions(make("l2cd")))


# ----------------------------------------------------------------------------- the bundle
def test_original_code_sets_every_ccd_handicap():
    pol = make("ccd", original_code=True)
    sigma = 0.006 / resolution(PX)
    assert (pol.ccd_reference, pol.demo_history, pol.drop_unstack_grasp, pol.rematch_rotations) == \
        ("test_match", "copies", True, "demo_action")
    assert pol.smooth_sigma_px == pytest.approx(sigma) and original_sigma_px(64) == pytest.approx(6 / 7)
    by_hand = make("ccd", ccd_reference="test_match", smooth_sigma_px=sigma, demo_history="copies",
                   drop_unstack_grasp=True, rematch_rotations="demo_action")
    got, want = decisions(pol), decisions(by_hand)
    assert same_decisions(got, want)
    assert not same_decisions(got, decisions(make("ccd")))
    opts = got[0][1]["options"]
    assert opts["original_code"] is True and opts["ccd_reference"] == "test_match"
    # the bundle overrides defaults and accepts its own values
    same = make("ccd", original_code=True, ccd_reference="test_match", demo_history="copies", drop_unstack_grasp=True)
    assert same_decisions(decisions(same), got)


def test_original_code_in_l2cd_copies_the_history_only():
    """The original's L2 path had no smoothing and kept the unstack grasp ASE."""
    pol = make("l2cd", original_code=True)
    assert (pol.demo_history, pol.drop_unstack_grasp, pol.smooth_sigma_px, pol.rematch_rotations) == \
        ("copies", False, 0.0, "all")
    assert same_decisions(decisions(pol), decisions(make("l2cd", demo_history="copies")))
    assert original_code_settings("l2cd", 64, original_code=True, ccd_reference="demo_action", smooth_sigma_px=0.0,
                                  demo_history="real", drop_unstack_grasp=True)["drop_unstack_grasp"] is False


@pytest.mark.parametrize("method", SSR_METHODS)
def test_conflicting_values_are_refused_in_one_line(method):
    with pytest.raises(OptionsError, match="original_code=true sets smooth_sigma_px") as err:
        method_options(method, {"original_code": True, "smooth_sigma_px": 0.85})
    assert "\n" not in str(err.value)
    with pytest.raises(OptionsError, match="has no such option"):     # the original's test-time backprop: not built
        method_options(method, {"test_backprop": True})
    ok = method_options(method, {"original_code": True, "ccd_reference": "test_match", "demo_history": "copies",
                                 "drop_unstack_grasp": True})
    assert ok.original_code and ok.smooth_sigma_px == 0.0
    method_options(method, {"smooth_sigma_px": 0.85, "demo_history": "copies"})    # without the bundle: free


def test_the_policy_refuses_them_too():
    with pytest.raises(ValueError, match="conflicts"):
        make("ccd", original_code=True, smooth_sigma_px=1.0)
    with pytest.raises(ValueError, match="demo_history"):
        make("ccd", demo_history="fake")


# ----------------------------------------------------------------------------- disk cache
def test_the_disk_cache_never_serves_an_ase_of_another_demo_history(tmp_path):
    one = [HistPatch("unstack")]
    _, d = make("ccd", one, cache_dir=tmp_path).act(live())
    real = sorted(tmp_path.rglob("*.pt"))
    assert d["demo_embeds"] == 2 and len(real) == 2
    _, d = make("ccd", [HistPatch("unstack")], cache_dir=tmp_path, demo_history="copies").act(live())
    assert d["cache_disk_hits"] == 0 and d["demo_embeds"] == 2
    copies = sorted(set(tmp_path.rglob("*.pt")) - set(real))
    assert len(copies) == 2 and all("_hcopies_" in f.name for f in copies)
    assert all(torch.load(f, weights_only=True)["demo_history"] == "copies" for f in copies)
    _, d = make("ccd", [HistPatch("unstack")], cache_dir=tmp_path, demo_history="copies").act(live())
    assert d["cache_disk_hits"] == 2
    # an entry of the real history under a copies name (a renamed or foreign file) is recomputed
    torch.save(torch.load(real[0], weights_only=True), copies[0])
    with pytest.warns(UserWarning, match="made with demo_history=real"):
        _, d = make("ccd", [HistPatch("unstack")], cache_dir=tmp_path, demo_history="copies").act(live())
    assert d["cache_disk_hits"] == 1 and d["demo_embeds"] == 1
    _, d = make("ccd", [HistPatch("unstack")], cache_dir=tmp_path).act(live())         # the default: its own
    assert d["cache_disk_hits"] == 2


# ----------------------------------------------------------------------------- fingerprints
def _inputs(method: str, **options) -> dict:
    opts = asdict(method_options(method, options))
    return trial_inputs(method=method, options=opts, policy_seed=0, profile={"world": {"heightmap_px": 64}},
                        env={"name": "sim"}, fold="row", trial=0, trial_seed=100000,
                        checkpoints={"spotq-stack": "0" * 64}, demos={"demo-row-0": "1" * 64})


@pytest.mark.parametrize("method", SSR_METHODS)
def test_fingerprints_hold_at_default_and_take_each_switch(method):
    default = _inputs(method)
    switches = ("original_code", "demo_history", "drop_unstack_grasp")
    assert not set(switches) & set(default["method"]["options"])
    assert fingerprint(_inputs(method, original_code=False, demo_history="real", drop_unstack_grasp=False)) \
        == fingerprint(default)
    for key, value in (("original_code", True), ("demo_history", "copies"), ("drop_unstack_grasp", True)):
        changed = _inputs(method, **{key: value})
        assert changed["method"]["options"][key] == value and fingerprint(changed) != fingerprint(default)


# ----------------------------------------------------------------------------- records
def test_decisions_with_dropped_pairs_are_written_read_and_drawn(tmp_path):
    pol = make("ccd", original_code=True)
    path = tmp_path / "trial_000.mcap"
    meta = {"trial": {"method": "ssr_ccd", "fold": "stack", "task": "stack", "env": "sim", "trial": 0, "seed": 1}}
    with R.TrialWriter(path, meta) as w:
        for s, o in enumerate(OBS[:2]):
            _, d = pol.act(o)
            w.log_observation(s, o.color, o.height)
            w.log_decision(s, d)
            w.log_step(s, {"primitive": o.primitive})
        w.log_summary({**meta["trial"], "success": False, "n_actions": 2, "ideal_actions": 6, "max_progress": 1,
                       "progress_seq": [1, 1, 1], "had_reversal": False, "train_steps": 0, "annotated_actions": 12})
    rec = R.read_trial(path)
    assert [len(d["pairs"]) for d in rec.decisions] == [4, 6]
    assert [d["options"]["dropped_policies"] for d in rec.decisions] == [["unstack"], []]
    views = steps(rec)
    assert [len(v.demos) for v in views] == [4, 6]
    for v in views:
        marks = decision_marks(v.decision, Layout.for_px(PX))
        assert sum(m.chosen for m in marks) == 1
    json.dumps(rec.decisions)
